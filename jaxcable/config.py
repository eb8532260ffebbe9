r"""Parsing of robot files (TOML) into typed objects, at the edge of the library.

A robot file has two tables (units SI; ``sweeps/robots/paper.toml`` is the paper's robot)::

    name = "paper"            # optional
    description = "..."       # optional

    [robot]
    anchors = [[0, 0, 1], [2.4, 0, 1], [2.4, 1.6, 1], [0, 1.6, 1]]   # (m, 3) [m]
    mass = 3.0                # [kg]
    gravity = [0, 0, -9.81]   # [m/s^2]
    tau_min = 5.0             # [N], scalar or one per cable
    tau_max = 50.0

    [actuator]                # scalars or one value per cable
    rho = 0.04                # drum radius [m]
    jm = 5e-4                 # motor inertia [kg m^2]
    b = 1.6e-3                # viscous friction [N m s]
    c_min = -2.0              # torque bounds [N m]; pulling is negative
    c_max = 2.0

Every error is a :class:`ConfigError` naming the file, the key and what is expected.
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any

import numpy as np

from jaxcable.robot import CableRobot, make_robot

__all__ = [
    "ConfigError",
    "load_robot",
    "robot_from_dict",
    "load_sweep",
    "sweep_from_dict",
    "apply_overrides",
    "load_case",
    "case_from_dict",
    "ROBOT_KEYS",
    "ACTUATOR_KEYS",
]

ROBOT_KEYS = ("anchors", "mass", "gravity", "tau_min", "tau_max")
ACTUATOR_KEYS = ("rho", "jm", "b", "c_min", "c_max")
_TOP_KEYS = ("name", "description", "robot", "actuator")


class ConfigError(ValueError):
    """A configuration file or value is invalid; the message names the file, key and fix."""


def read_toml(path: str | Path) -> tuple[dict[str, Any], str]:
    """Read a TOML file; returns ``(data, text)``. Errors name the file."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as err:
        raise ConfigError(f"{path}: cannot read the file ({err.strerror})") from err
    try:
        return tomllib.loads(text), text
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"{path}: not valid TOML: {err}") from err


def numeric(value: Any, where: str, *, ndim: int | tuple[int, ...] | None = None) -> np.ndarray:
    """A TOML value as a float array; ``where`` names it in errors (``file: key``)."""
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ConfigError(
            f"{where}: expected a number or an array of numbers, got {value!r}"
        ) from None
    if isinstance(value, bool) or arr.dtype == object:
        raise ConfigError(f"{where}: expected a number or an array of numbers, got {value!r}")
    ndims = (ndim,) if isinstance(ndim, int) else ndim
    if ndims is not None and arr.ndim not in ndims:
        raise ConfigError(f"{where}: expected {ndims} dimension(s), got shape {arr.shape}")
    return arr


def _table(data: dict, key: str, where: str) -> dict:
    if key not in data:
        raise ConfigError(f"{where}: missing table [{key}]")
    if not isinstance(data[key], dict):
        raise ConfigError(f"{where}: [{key}] must be a table, got {type(data[key]).__name__}")
    return data[key]


def robot_from_dict(data: dict[str, Any], where: str = "<robot>") -> CableRobot:
    r"""Build a robot from the parsed TOML tables (see the module docstring for the keys)."""
    unknown = set(data) - set(_TOP_KEYS)
    if unknown:
        raise ConfigError(f"{where}: unknown key(s) {sorted(unknown)}; expected {_TOP_KEYS}")
    values: dict[str, np.ndarray] = {}
    for table, keys in (("robot", ROBOT_KEYS), ("actuator", ACTUATOR_KEYS)):
        tab = _table(data, table, where)
        extra = set(tab) - set(keys)
        if extra:
            raise ConfigError(
                f"{where}: [{table}] unknown key(s) {sorted(extra)}; expected {list(keys)}"
            )
        for key in keys:
            if key not in tab:
                raise ConfigError(f"{where}: [{table}] missing key '{key}'")
            values[key] = numeric(tab[key], f"{where}: [{table}] {key}")
    try:
        return make_robot(**values)
    except ValueError as err:
        name = str(err).split(":", 1)[0]
        table = "robot" if name in ROBOT_KEYS else "actuator"
        raise ConfigError(f"{where}: [{table}] {err}") from None


def load_robot(path: str | Path) -> CableRobot:
    r"""Load a robot file (TOML, see the module docstring). Raises :class:`ConfigError`."""
    data, _ = read_toml(path)
    return robot_from_dict(data, str(path))


# --------------------------------------------------------------------------- sweep files

SWEEP_DOC = "docs/sweeps.md"
_SWEEP_TOP = ("name", "description", "robot", "grid", "direction", "lines", "motion", "variant",
              "params", "run")  # fmt: skip
_AXIS_KEYS = ("start", "stop", "num", "step", "values")


def apply_overrides(data: dict, overrides: list[str] | tuple[str, ...], where: str) -> dict:
    r"""Apply ``--set KEY=VALUE`` overrides (dotted keys, TOML values) to parsed TOML data,
    e.g. ``grid.x.num=2401`` or ``variant.method="iterative"``. Returns a new dict."""
    import copy

    data = copy.deepcopy(data)
    for item in overrides:
        key, sep, text = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise ConfigError(f"--set {item!r}: expected KEY=VALUE, e.g. grid.x.num=2401")
        try:
            value = tomllib.loads(f"v = {text.strip()}")["v"]
        except tomllib.TOMLDecodeError:
            raise ConfigError(
                f'--set {item!r}: the value is not TOML (quote strings: key="text")'
            ) from None
        node = data
        parts = key.split(".")
        for i, part in enumerate(parts[:-1]):
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                raise ConfigError(
                    f"{where}: --set {key}: '{'.'.join(parts[: i + 1])}' is a value, not a table"
                )
        node[parts[-1]] = value
    return data


def _axis_values(value: Any, where: str) -> np.ndarray:
    """An axis: a number, a list of numbers, or a table {start, stop, num | step} / {values}."""
    if isinstance(value, dict):
        extra = set(value) - set(_AXIS_KEYS)
        if extra:
            raise ConfigError(
                f"{where}: unknown key(s) {sorted(extra)}; an axis is a number, a list, "
                f"{{start, stop, num}}, {{start, stop, step}} or {{values}}"
            )
        if "values" in value:
            if len(value) != 1:
                raise ConfigError(f"{where}: 'values' cannot be combined with other keys")
            return _axis_values(value["values"], where)
        for key in ("start", "stop"):
            if key not in value:
                raise ConfigError(f"{where}: missing key '{key}' (and 'num' or 'step')")
        start = float(numeric(value["start"], f"{where}.start", ndim=0))
        stop = float(numeric(value["stop"], f"{where}.stop", ndim=0))
        if ("num" in value) == ("step" in value):
            raise ConfigError(f"{where}: give exactly one of 'num' (count) or 'step' (spacing)")
        if "num" in value:
            num = value["num"]
            if isinstance(num, bool) or not isinstance(num, int):
                raise ConfigError(f"{where}.num: expected an integer count, got {num!r}")
            if num < 1:
                raise ConfigError(f"{where}.num: empty range (num = {num}); use num >= 1")
            if num == 1 and start != stop:
                raise ConfigError(f"{where}: num = 1 needs start == stop (or give a number)")
            return np.linspace(start, stop, num)
        step = float(numeric(value["step"], f"{where}.step", ndim=0))
        if step <= 0:
            raise ConfigError(f"{where}.step: expected a positive spacing, got {step}")
        if stop < start:
            raise ConfigError(f"{where}: empty range (stop {stop} < start {start})")
        # Round the count so that stop is included despite floating-point spacing.
        n = int(np.floor((stop - start) / step + 1e-9)) + 1
        return start + step * np.arange(n)
    arr = numeric(value, where, ndim=(0, 1))
    arr = np.atleast_1d(arr)
    if arr.size == 0:
        raise ConfigError(f"{where}: empty list; give at least one value")
    if not np.all(np.isfinite(arr)):
        raise ConfigError(f"{where}: values must be finite")
    if len(np.unique(arr)) != arr.size:
        raise ConfigError(f"{where}: repeated values {arr.tolist()}; coordinates must differ")
    return arr


def _keys(tab: Any, name: str, allowed: tuple[str, ...], where: str, required=()) -> dict:
    if not isinstance(tab, dict):
        raise ConfigError(f"{where}: [{name}] must be a table, got {type(tab).__name__}")
    extra = set(tab) - set(allowed)
    if extra:
        raise ConfigError(
            f"{where}: [{name}] unknown key(s) {sorted(extra)}; expected some of {list(allowed)} "
            f"(see {SWEEP_DOC})"
        )
    for key in required:
        if key not in tab:
            raise ConfigError(f"{where}: [{name}] missing key '{key}' (see {SWEEP_DOC})")
    return tab


def _point(value: Any, where: str) -> np.ndarray:
    arr = numeric(value, where, ndim=1)
    if arr.shape != (3,):
        raise ConfigError(f"{where}: expected a point [x, y, z] in m, got {value!r}")
    return arr


def _inside_frame(p: np.ndarray, robot: CableRobot, where: str) -> None:
    """The frame is the anchors' bounding box in x and y, below the highest anchor."""
    a = np.asarray(robot.anchors)
    lo, hi = a.min(axis=0), a.max(axis=0)
    if not (lo[0] <= p[0] <= hi[0] and lo[1] <= p[1] <= hi[1] and p[2] < hi[2]):
        raise ConfigError(
            f"{where}: the point {p.tolist()} is outside the frame (x in [{lo[0]:g}, {hi[0]:g}], "
            f"y in [{lo[1]:g}, {hi[1]:g}], z < {hi[2]:g} m); move the safe pose inside it"
        )


def _robot_table(data: dict, where: str, base_dir, *, intact_ok: bool):
    """The [robot] table of a sweep or case file: a robot file (default the paper's) with
    overrides, and the broken cable's 1-based number (0 = intact, if ``intact_ok``)."""
    from jaxcable.robot import paper_robot

    rob = _keys(data.get("robot", {}), "robot", ("file", "broken") + ROBOT_KEYS + ACTUATOR_KEYS,
                where, required=("broken",))  # fmt: skip
    if "file" in rob:
        if not isinstance(rob["file"], str):
            raise ConfigError(f"{where}: [robot] file must be a path string, got {rob['file']!r}")
        robot = load_robot(Path(base_dir) / rob["file"])
    else:
        robot = paper_robot()
    changes = {k: numeric(v, f"{where}: [robot] {k}") for k, v in rob.items()
               if k not in ("file", "broken")}  # fmt: skip
    if changes:
        try:
            robot = robot.replace(**changes)
        except ValueError as err:
            raise ConfigError(f"{where}: [robot] {err}") from None
    m = robot.n_cables
    broken = rob["broken"]
    lo = 0 if intact_ok else 1
    if isinstance(broken, bool) or not isinstance(broken, int) or not lo <= broken <= m:
        expected = (
            f"0 (intact) or a cable number 1..{m}"
            if intact_ok
            else (f"the failing cable's number 1..{m}")
        )
        raise ConfigError(
            f"{where}: [robot] broken: expected {expected} (1-based, as in the paper), "
            f"got {broken!r}"
        )
    return robot, broken


def sweep_from_dict(
    data: dict[str, Any], where: str = "<sweep>", *, base_dir: str | Path = ".", text: str = ""
):
    r"""Build a :class:`~jaxcable.sweep.SweepSpec` from parsed sweep TOML (``docs/sweeps.md``).

    Returns ``(spec, chunk_items)``. Every problem raises :class:`ConfigError` naming the
    file, the table and key, and the fix, before any work is done.
    """
    from jaxcable.sweep import (
        DEFAULT_CHUNK_ITEMS,
        PARAM_UNITS,
        Axis,
        SweepSpec,
        fibonacci_sphere,
        line_directions,
    )

    extra = set(data) - set(_SWEEP_TOP)
    if extra:
        raise ConfigError(
            f"{where}: unknown table(s) or key(s) {sorted(extra)}; expected some of "
            f"{list(_SWEEP_TOP)} (see {SWEEP_DOC})"
        )
    for key in ("name", "description"):
        if key in data and not isinstance(data[key], str):
            raise ConfigError(f"{where}: '{key}' must be a string, got {data[key]!r}")

    # [robot]: a file (default the paper's) with overrides, and the broken cable.
    robot, broken = _robot_table(data, where, base_dir, intact_ok=True)
    m = robot.n_cables
    if broken and m - 1 < 3:
        raise ConfigError(f"{where}: [robot] broken: {m} cables minus one leave fewer than 3")
    broken_index = None if broken == 0 else broken - 1

    # Positions and directions: [grid] + [direction], or [lines].
    if ("grid" in data) == ("lines" in data):
        raise ConfigError(f"{where}: give exactly one of [grid] (with [direction]) or [lines]")
    direction_coords: dict = {}
    if "grid" in data:
        grid = _keys(data["grid"], "grid", ("x", "y", "z"), where, required=("x", "y", "z"))
        axes = tuple(Axis(c, _axis_values(grid[c], f"{where}: [grid] {c}"), "m") for c in "xyz")
        if "direction" not in data:
            raise ConfigError(
                f"{where}: missing table [direction] (towards = [x, y, z], vectors = [[...]] "
                f"or sphere = N)"
            )
        dtab = _keys(data["direction"], "direction", ("towards", "vectors", "sphere"), where)
        given = [k for k in ("towards", "vectors", "sphere") if k in dtab]
        if len(given) != 1:
            raise ConfigError(
                f"{where}: [direction] give exactly one of towards = [x, y, z] (a safe pose), "
                f"vectors = [[dx, dy, dz], ...] or sphere = N, got {given or 'none'}"
            )
        rule = given[0]
        target = directions = None
        if rule == "towards":
            target = _point(dtab["towards"], f"{where}: [direction] towards")
            _inside_frame(target, robot, f"{where}: [direction] towards")
        elif rule == "vectors":
            directions = numeric(dtab["vectors"], f"{where}: [direction] vectors", ndim=2)
            if directions.shape[1] != 3 or len(directions) == 0:
                raise ConfigError(
                    f"{where}: [direction] vectors: expected a list of [dx, dy, dz], got shape "
                    f"{directions.shape}"
                )
            norms = np.linalg.norm(directions, axis=1)
            if np.any(norms == 0):
                raise ConfigError(f"{where}: [direction] vectors: a zero vector has no direction")
            directions = directions / norms[:, None]
        else:
            n = dtab["sphere"]
            if isinstance(n, bool) or not isinstance(n, int) or n < 1:
                raise ConfigError(
                    f"{where}: [direction] sphere: expected a number of directions >= 1, got {n!r}"
                )
            directions = fibonacci_sphere(n)
    else:
        if "direction" in data:
            raise ConfigError(f"{where}: [direction] belongs with [grid]; [lines] aim at 'center'")
        lines = _keys(data["lines"], "lines", ("center", "azimuth_deg", "elevation_deg",
                      "distance"), where, required=("center", "azimuth_deg", "elevation_deg",
                      "distance"))  # fmt: skip
        target = _point(lines["center"], f"{where}: [lines] center")
        _inside_frame(target, robot, f"{where}: [lines] center")
        az = _axis_values(lines["azimuth_deg"], f"{where}: [lines] azimuth_deg")
        el = _axis_values(lines["elevation_deg"], f"{where}: [lines] elevation_deg")
        directions, az_all, el_all = line_directions(az, el)
        direction_coords = {"azimuth_deg": az_all, "elevation_deg": el_all}
        axes = (Axis("distance", _axis_values(lines["distance"], f"{where}: [lines] distance"),
                     "m"),)  # fmt: skip
        rule = "line"

    motion = _keys(data.get("motion", {}), "motion", ("speed",), where)
    speed = float(numeric(motion.get("speed", 0.0), f"{where}: [motion] speed", ndim=0))

    variant = _keys(data.get("variant", {}), "variant", ("actuator", "method"), where)
    act = variant.get("actuator", [False, True])
    act = [act] if isinstance(act, bool) else act
    if not isinstance(act, list) or not act or not all(isinstance(a, bool) for a in act):
        raise ConfigError(
            f"{where}: [variant] actuator: expected true, false or [false, true], got {act!r}"
        )
    if len(set(act)) != len(act):
        raise ConfigError(f"{where}: [variant] actuator: repeated value in {act}")
    method = variant.get("method", "exact")
    if method not in ("exact", "iterative"):
        raise ConfigError(
            f'{where}: [variant] method: expected "exact" or "iterative", got {method!r}'
        )
    if method == "iterative" and False in act:
        raise ConfigError(
            f"{where}: [variant] the iterative method always includes actuator dynamics; "
            f'set actuator = true or method = "exact"'
        )

    ptab = _keys(data.get("params", {}), "params", tuple(PARAM_UNITS), where)
    params = tuple(
        Axis(k, _axis_values(v, f"{where}: [params] {k}"), PARAM_UNITS[k]) for k, v in ptab.items()
    )
    if "speed" in ptab and "speed" in motion:
        raise ConfigError(f"{where}: speed is both fixed in [motion] and swept in [params]")
    for p in params:  # every value must give a valid robot (checked now, not mid-sweep)
        if p.name == "speed":
            continue
        for value in p.values:
            try:
                robot.replace(**{p.name: value})
            except ValueError as err:
                raise ConfigError(f"{where}: [params] {p.name} = {value:g}: {err}") from None

    run = _keys(data.get("run", {}), "run", ("chunk_items",), where)
    chunk_items = run.get("chunk_items", DEFAULT_CHUNK_ITEMS)
    if isinstance(chunk_items, bool) or not isinstance(chunk_items, int) or chunk_items < 1:
        raise ConfigError(f"{where}: [run] chunk_items: expected a positive integer")

    spec = SweepSpec(
        robot=robot, broken=broken_index, rule=rule, axes=axes, target=target,
        directions=directions, direction_coords=direction_coords, speed=speed, params=params,
        actuator=tuple(act), method=method, name=data.get("name", Path(where).stem),
        description=data.get("description", ""), text=text, source=where,
    )  # fmt: skip
    return spec, chunk_items


def load_sweep(path: str | Path, overrides: list[str] | tuple[str, ...] = ()):
    r"""Load a sweep file (``docs/sweeps.md``), applying ``--set`` style ``overrides``.

    Returns ``(spec, chunk_items)``; raises :class:`ConfigError` before any work."""
    data, text = read_toml(path)
    data = apply_overrides(data, overrides, str(path))
    if overrides:
        text += "\n# --set overrides\n" + "".join(f"# {o}\n" for o in overrides)
    return sweep_from_dict(data, str(path), base_dir=Path(path).parent, text=text)


# --------------------------------------------------------------------------- failure cases

CASE_DOC = "docs/recovery.md"
_CASE_TOP = ("name", "description", "robot", "failure", "safe_pose", "strategy", "control",
             "simulation")  # fmt: skip
_STRATEGY_KEYS = ("connecting", "connect_threshold", "detection_delay", "max_connect_s", "limits",
                  "limits_resolution", "max_replans", "angles")  # fmt: skip
_CONTROL_KEYS = ("rate", "kp", "kd", "kp_line", "kd_line")
_SIM_KEYS = ("duration", "substeps", "stab_omega")


def _float(tab, key, where, *, positive=False, nonneg=False):
    value = float(numeric(tab[key], f"{where} {key}", ndim=0))
    if positive and not value > 0:
        raise ConfigError(f"{where} {key}: expected a positive number, got {value}")
    if nonneg and value < 0:
        raise ConfigError(f"{where} {key}: expected a non-negative number, got {value}")
    return value


def _int(tab, key, where, lo=1):
    value = tab[key]
    if isinstance(value, bool) or not isinstance(value, int) or value < lo:
        raise ConfigError(f"{where} {key}: expected an integer >= {lo}, got {value!r}")
    return value


def case_from_dict(data: dict[str, Any], where: str = "<case>", *, base_dir: str | Path = "."):
    r"""Build ``(robot, case, settings, info)`` from parsed failure-case TOML
    (``docs/recovery.md``); every problem raises :class:`ConfigError` naming the key and fix."""
    import jax.numpy as jnp

    from jaxcable.simulate import FailureCase, Settings
    from jaxcable.workspace import slice_barycentre, static_equilibrium

    extra = set(data) - set(_CASE_TOP)
    if extra:
        raise ConfigError(
            f"{where}: unknown table(s) or key(s) {sorted(extra)}; expected some of "
            f"{list(_CASE_TOP)} (see {CASE_DOC})"
        )
    robot, broken = _robot_table(data, where, base_dir, intact_ok=False)
    m = robot.n_cables
    if np.any(np.asarray(robot.jm) <= 0):
        raise ConfigError(f"{where}: [robot] jm: the simulation needs a positive motor inertia")

    fail = _keys(data.get("failure", {}), "failure", ("time", "position", "velocity"), where,
                 required=("time", "position", "velocity"))  # fmt: skip
    t_fail = _float(fail, "time", f"{where}: [failure]", nonneg=True)
    r_fail = _point(fail["position"], f"{where}: [failure] position")
    _inside_frame(r_fail, robot, f"{where}: [failure] position")
    v_fail = _point(fail["velocity"], f"{where}: [failure] velocity")

    sp_tab = _keys(data.get("safe_pose", {}), "safe_pose", ("position", "height", "bounded"),
                   where)  # fmt: skip
    if ("position" in sp_tab) == ("height" in sp_tab):
        raise ConfigError(
            f"{where}: [safe_pose] give exactly one of position = [x, y, z] (explicit) or "
            f"height = z (the barycentre of the residual workspace's slice, as the paper)"
        )
    bounded = sp_tab.get("bounded", False)
    if not isinstance(bounded, bool):
        raise ConfigError(f"{where}: [safe_pose] bounded: expected true or false")
    if "position" in sp_tab:
        sp = _point(sp_tab["position"], f"{where}: [safe_pose] position")
        _inside_frame(sp, robot, f"{where}: [safe_pose] position")
        sp_source = "explicit"
    else:
        z = _float(sp_tab, "height", f"{where}: [safe_pose]")
        try:
            sp = slice_barycentre(robot, z, broken - 1, bounded=bounded)
        except ValueError as err:
            raise ConfigError(f"{where}: [safe_pose] height: {err}; choose another") from None
        sp_source = f"barycentre of the {'bounded' if bounded else 'SEW'} slice at z = {z:g} m"
    if not bool(static_equilibrium(robot, sp, broken - 1)):
        raise ConfigError(
            f"{where}: [safe_pose] {np.round(sp, 4).tolist()} is not in the residual static "
            f"workspace with cable {broken} broken (no tensions within [tau_min, tau_max] hold "
            f"the end effector there); choose a safe pose inside it"
        )

    strat = _keys(data.get("strategy", {}), "strategy", _STRATEGY_KEYS, where)
    ctrl = _keys(data.get("control", {}), "control", _CONTROL_KEYS, where)
    sim = _keys(data.get("simulation", {}), "simulation", _SIM_KEYS, where)
    kw: dict[str, Any] = {}
    connect = strat.get("connecting", "lp")
    if connect not in ("lp", "iterative"):
        raise ConfigError(f"{where}: [strategy] connecting: expected \"lp\" or \"iterative\", "
                          f"got {connect!r}")  # fmt: skip
    if connect == "lp" and m - 1 != 3:
        raise ConfigError(f"{where}: [strategy] connecting = \"lp\" needs 3 live cables "
                          f"(a 4-cable robot); use \"iterative\"")  # fmt: skip
    limits = strat.get("limits", "exact")
    if limits not in ("exact", "iterative"):
        raise ConfigError(f"{where}: [strategy] limits: expected \"exact\" or \"iterative\", "
                          f"got {limits!r}")  # fmt: skip
    kw.update(connect=connect, limits_method=limits)
    for key in ("connect_threshold", "max_connect_s"):
        if key in strat:
            kw[key] = _float(strat, key, f"{where}: [strategy]", positive=True)
    for key in ("detection_delay", "limits_resolution"):
        if key in strat:
            kw[key] = _float(strat, key, f"{where}: [strategy]", nonneg=True)
    for key in ("max_replans",):
        if key in strat:
            kw[key] = _int(strat, key, f"{where}: [strategy]", lo=0)
    if "angles" in strat:
        kw["angles"] = _int(strat, "angles", f"{where}: [strategy]", lo=2)
    for key in ("rate", "kp", "kd", "kp_line", "kd_line"):
        if key in ctrl:
            kw[key] = _float(ctrl, key, f"{where}: [control]", positive=True)
    if "duration" in sim:
        kw["duration"] = _float(sim, "duration", f"{where}: [simulation]", positive=True)
    if "substeps" in sim:
        kw["substeps"] = _int(sim, "substeps", f"{where}: [simulation]")
    if "stab_omega" in sim:
        kw["stab_omega"] = _float(sim, "stab_omega", f"{where}: [simulation]", positive=True)
    settings = Settings(**kw)
    if settings.duration * settings.rate < 1 or settings.duration <= t_fail:
        raise ConfigError(f"{where}: [simulation] duration must exceed the failure time "
                          f"({t_fail} s)")  # fmt: skip
    case = FailureCase(
        r_fail=jnp.asarray(r_fail), v_fail=jnp.asarray(v_fail), t_fail=jnp.asarray(t_fail),
        sp=jnp.asarray(sp), broken=jnp.asarray(broken - 1),
    )  # fmt: skip
    info = {"name": data.get("name", Path(where).stem), "description": data.get("description", ""),
            "sp_source": sp_source, "broken_cable": broken}  # fmt: skip
    return robot, case, settings, info


def load_case(path: str | Path, overrides: list[str] | tuple[str, ...] = ()):
    r"""Load a failure-case file (``docs/recovery.md``) with ``--set`` overrides; returns
    ``(robot, case, settings, info)`` with ``info["text"]`` the file's text."""
    data, text = read_toml(path)
    data = apply_overrides(data, overrides, str(path))
    if overrides:
        text += "\n# --set overrides\n" + "".join(f"# {o}\n" for o in overrides)
    robot, case, settings, info = case_from_dict(data, str(path), base_dir=Path(path).parent)
    info["text"] = text
    info["source"] = str(path)
    return robot, case, settings, info
