r"""A rollout as labelled data: the :class:`xarray.Dataset` of one recovery's time series."""

from __future__ import annotations

import numpy as np

from jaxcable._version import __version__
from jaxcable.chunks import encode_attrs
from jaxcable.model.robot import robot_dict

__all__ = ["trajectory_dataset", "summary_dict", "FORMAT"]

FORMAT = "jaxcable-rollout/1"


def trajectory_dataset(robot, traj, summary, info: dict | None = None, case=None):
    r"""A rollout (:func:`jaxcable.simulate`) as a labelled :class:`xarray.Dataset`: dimensions
    ``time`` [s], ``axis`` (0, 1, 2 = x, y, z) and ``cable`` (1-based, as in the paper); the
    failure (``r_fail``, ``v_fail``, ``t_fail``, ``sp``, ``broken`` 1-based) as variables when
    ``case`` is given; the summary, the robot and the case file's text in the attributes (JSON
    strings: netCDF holds them). :func:`jaxcable.io.store.write_dataset` writes it."""
    import xarray as xr

    from jaxcable.recovery.types import PHASES

    m = robot.n_cables
    t = np.asarray(traj.t)
    # The ``axis`` dimension (x, y, z) has an integer coordinate: Zarr v3 has no stable
    # string dtype; the names are in its attributes.
    coords = {
        "time": ("time", t, {"units": "s"}),
        "cable": ("cable", np.arange(1, m + 1), {"long_name": "cable (1-based)"}),
        "axis": ("axis", np.arange(3), {"long_name": "axis", "flag_meanings": "x y z"}),
    }

    def var(x, dims, units, long_name, **extra):
        return (dims, np.asarray(x), {"units": units, "long_name": long_name, **extra})

    data = {
        "r": var(traj.r, ("time", "axis"), "m", "end-effector position"),
        "v": var(traj.v, ("time", "axis"), "m/s", "end-effector velocity"),
        "r_est": var(traj.r_est, ("time", "axis"), "m", "position by direct kinematics"),
        "a_cmd": var(traj.a_cmd, ("time", "axis"), "m/s^2", "commanded acceleration"),
        "tension": var(traj.tau, ("time", "cable"), "N", "cable tension (plant)"),
        "torque": var(traj.c, ("time", "cable"), "N m", "applied motor torque"),
        "taut": var(np.asarray(traj.taut, bool), ("time", "cable"), "1", "cable taut"),
        "phase": var(
            np.asarray(traj.phase, np.int32),
            ("time",),
            "1",
            "phase",
            flag_values=list(range(len(PHASES))),
            flag_meanings=" ".join(PHASES),
        ),
        "a_min": var(traj.lo, ("time",), "m/s^2", "lower acceleration limit along the line"),
        "a_max": var(traj.hi, ("time",), "m/s^2", "upper acceleration limit along the line"),
        "v_perp": var(traj.v_perp, ("time",), "m/s", "speed orthogonal to the direction of SP"),
    }
    if case is not None:
        data.update(
            r_fail=var(case.r_fail, ("axis",), "m", "end-effector position at the failure"),
            v_fail=var(case.v_fail, ("axis",), "m/s", "end-effector velocity at the failure"),
            sp=var(case.sp, ("axis",), "m", "safe pose"),
            t_fail=var(case.t_fail, (), "s", "failure time"),
            broken=var(np.asarray(case.broken, np.int32) + 1, (), "1", "broken cable (1-based)"),
        )
        if case.broken2 is not None and int(case.broken2) >= 0:  # a second failure
            data.update(
                broken2=var(
                    np.asarray(case.broken2, np.int32) + 1,
                    (),
                    "1",
                    "second broken cable (1-based)",
                ),
                t_fail2=var(case.t_fail2, (), "s", "second failure time"),
                sp2=var(case.sp2, ("axis",), "m", "safe pose after the second failure"),
            )
    attrs = {
        "format": FORMAT,
        "jaxcable_version": __version__,
        "robot": robot_dict(robot),
        "summary": summary_dict(summary),
    }
    for key, value in (info or {}).items():
        attrs[f"case_{key}"] = value
    return xr.Dataset(data, coords=coords, attrs=encode_attrs(attrs))


def summary_dict(summary) -> dict:
    r"""A :class:`~jaxcable.recovery.types.Summary` as plain JSON types (NaN -> None)."""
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
