r"""Sweep results as labelled data: the :class:`xarray.Dataset` layout of a sweep.

Data variables ``a_min``, ``a_max`` [m/s^2] and ``feasible`` over the spec's dimensions (and
``d_a_min_d_<p>``, ``d_a_max_d_<p>`` for the spec's ``derivatives``),
coordinates in SI units, and attributes with the robot, the sweep file's text, the package
version and a fingerprint of the sweep (nested values as JSON strings, which netCDF holds:
:func:`jaxcable.chunks.decode_attr` reads them back). :func:`jaxcable.maps.engine.compute`
returns this layout in memory; :mod:`jaxcable.io.store` writes the same layout to Zarr.
"""

from __future__ import annotations

import numpy as np

from jaxcable._version import __version__
from jaxcable.chunks import ResultLayout, Variable, plan_chunks
from jaxcable.maps.spec import DEFAULT_CHUNK_ITEMS, PARAM_UNITS, SweepSpec, derivative_name
from jaxcable.model.robot import robot_dict

__all__ = ["FORMAT", "VARS", "sweep_layout", "coords", "dataset_from_arrays"]

FORMAT = "jaxcable-sweep/1"
VARS = {
    "a_min": ("smallest acceleration along the direction", "m/s^2"),
    "a_max": ("largest acceleration along the direction", "m/s^2"),
    "feasible": ("static and dynamic equilibrium possible (else limits are NaN)", "1"),
}


def coords(spec: SweepSpec) -> dict[str, tuple[tuple[str, ...], np.ndarray, dict]]:
    """name -> (dims, values, attrs) for every coordinate variable."""
    out: dict[str, tuple[tuple[str, ...], np.ndarray, dict]] = {}
    for p in spec.params:
        out[p.name] = ((p.name,), p.values, {"units": PARAM_UNITS[p.name]})
    out["actuator"] = (
        ("actuator",),
        np.asarray(spec.actuator, bool),
        {"long_name": "with actuator dynamics (torque rows of eq. 17)"},
    )
    for a in spec.axes:
        out[a.name] = ((a.name,), a.values, {"units": a.units})
    if spec.directions is not None:
        dirs = np.asarray(spec.directions, float)
        out["direction"] = (("direction",), np.arange(len(dirs)), {"long_name": "direction index"})
        for i, c in enumerate("xyz"):
            label = "line unit vector e" if spec.rule == "line" else "unit direction d"
            out[f"dir_{c}"] = (("direction",), dirs[:, i], {"long_name": f"{label}, {c}"})
        for name, values in spec.direction_coords.items():
            out[name] = (("direction",), np.asarray(values, float), {"units": "deg"})
    return out


def sweep_layout(spec: SweepSpec, chunk_items: int = DEFAULT_CHUNK_ITEMS) -> ResultLayout:
    r"""The :class:`~jaxcable.chunks.ResultLayout` of a sweep: its variables, coordinates,
    attributes and chunks (at most ``chunk_items`` items each)."""
    plan = plan_chunks(spec.shape, len(spec.params) + 1, chunk_items)
    variables = {
        name: Variable(
            dtype=np.dtype(bool) if name == "feasible" else spec.dtype,
            fill=False if name == "feasible" else np.nan,
            attrs={"long_name": long_name, "units": units},
        )
        for name, (long_name, units) in VARS.items()
    }
    for p in spec.derivatives:
        for limit in ("a_min", "a_max"):
            variables[derivative_name(limit, p)] = Variable(
                dtype=spec.dtype,
                fill=np.nan,
                attrs={
                    "long_name": f"d {limit} / d {p} (forward mode; NaN where infeasible)",
                    "units": f"m/s^2 per {PARAM_UNITS[p]}",
                },
            )
    attrs = {
        "title": f"jaxcable acceleration limits: {spec.name}",
        "sweep_name": spec.name,
        "sweep_description": spec.description,
        "sweep_text": spec.text,
        "sweep_source": spec.source,
        "jaxcable_version": __version__,
        "robot": robot_dict(spec.robot),
        # User-facing cable numbers are 1-based (paper); 0 means the intact robot.
        "broken_cable": 0 if spec.broken is None else spec.broken + 1,
        "direction_rule": spec.rule,
        "target": None if spec.target is None else np.asarray(spec.target).tolist(),
        "speed_m_s": float(spec.speed),
        "method": spec.method,
        "units": "SI: m, m/s, m/s^2, N, N m, kg",
    }
    return ResultLayout(
        format=FORMAT,
        fingerprint=spec.fingerprint(),
        dims=spec.dims,
        plan=plan,
        variables=variables,
        coords=coords(spec),
        attrs=attrs,
    )


def dataset_from_arrays(spec: SweepSpec, a_min, a_max, feasible, *, chunk_items=None, **more):
    r"""A labelled :class:`xarray.Dataset` from full result arrays of ``spec.shape``
    (``more``: the derivative variables, by name)."""
    layout = sweep_layout(spec, chunk_items or DEFAULT_CHUNK_ITEMS)
    return layout.dataset({"a_min": a_min, "a_max": a_max, "feasible": feasible, **more})
