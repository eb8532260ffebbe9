r"""A rollout as labelled data: the :class:`xarray.Dataset` of one recovery's time series."""

from __future__ import annotations

import dataclasses
import json

import numpy as np

from jaxcable._version import __version__

__all__ = ["trajectory_dataset", "summary_dict"]


def trajectory_dataset(robot, traj, summary, info: dict | None = None):
    r"""A rollout (:func:`jaxcable.simulate.simulate`) as a labelled :class:`xarray.Dataset`:
    dimensions ``time`` [s], ``axis`` (x, y, z) and ``cable`` (1-based, as in the paper); the
    summary and the case file's text in the attributes. Write it with ``ds.to_zarr(path)``."""
    import xarray as xr

    from jaxcable.recovery.types import PHASES

    m = robot.n_cables
    t = np.asarray(traj.t)
    # The ``axis`` dimension (x, y, z) has no string coordinate: Zarr v3 has no stable string
    # dtype; its order is in the attributes.
    coords = {
        "time": ("time", t, {"units": "s"}),
        "cable": ("cable", np.arange(1, m + 1), {"long_name": "cable (1-based)"}),
    }

    def var(x, dims, units, long_name):
        return (dims, np.asarray(x), {"units": units, "long_name": long_name})

    data = {
        "r": var(traj.r, ("time", "axis"), "m", "end-effector position"),
        "v": var(traj.v, ("time", "axis"), "m/s", "end-effector velocity"),
        "r_est": var(traj.r_est, ("time", "axis"), "m", "position by direct kinematics"),
        "a_cmd": var(traj.a_cmd, ("time", "axis"), "m/s^2", "commanded acceleration"),
        "tension": var(traj.tau, ("time", "cable"), "N", "cable tension (plant)"),
        "torque": var(traj.c, ("time", "cable"), "N m", "applied motor torque"),
        "taut": var(traj.taut, ("time", "cable"), "1", "cable taut"),
        "phase": var(
            traj.phase,
            ("time",),
            "1",
            "phase: " + ", ".join(f"{i} {p}" for i, p in enumerate(PHASES)),
        ),
        "a_min": var(traj.lo, ("time",), "m/s^2", "lower acceleration limit along the line"),
        "a_max": var(traj.hi, ("time",), "m/s^2", "upper acceleration limit along the line"),
        "v_perp": var(traj.v_perp, ("time",), "m/s", "speed orthogonal to the direction of SP"),
    }
    attrs = {
        "format": "jaxcable-rollout/1",
        "jaxcable_version": __version__,
        "axis": "x, y, z (the 'axis' dimension)",
        "robot": {
            f.name: np.asarray(getattr(robot, f.name)).tolist() for f in dataclasses.fields(robot)
        },
        "summary": summary_dict(summary),
    }
    for key, value in (info or {}).items():
        attrs[f"case_{key}"] = value
    return xr.Dataset(data, coords=coords, attrs=json.loads(json.dumps(attrs)))


def summary_dict(summary) -> dict:
    r"""A :class:`~jaxcable.simulate.Summary` as plain JSON types (NaN -> None)."""
    out = {}
    for key, value in summary._asdict().items():
        x = np.asarray(value)
        if x.dtype == bool:
            out[key] = bool(x)
        elif np.issubdtype(x.dtype, np.integer):
            out[key] = int(x)
        else:
            out[key] = None if not np.isfinite(x) else float(x)
    return out
