"""Sweep files: every shipped file loads; every kind of bad file fails before any work with
the file, the key and the fix named; axes and --set overrides parse as documented."""

from pathlib import Path

import numpy as np
import pytest

from jaxcable.errors import ConfigError
from jaxcable.io import apply_overrides, load_sweep, sweep_from_dict

SWEEPS = Path(__file__).resolve().parent.parent / "sweeps"
# Sweep files; the failure cases (a [failure] table, jaxcable simulate) are tested elsewhere.
SHIPPED = sorted(
    p.name for p in SWEEPS.glob("*.toml") if "[grid]" in p.read_text() or "[lines]" in p.read_text()
)

GOOD = """
name = "t"
[robot]
broken = 3
[grid]
x = { start = 0.0, stop = 2.4, num = 5 }
y = [0.2, 0.8]
z = 0.3
[direction]
towards = [0.55, 0.6, 0.3]
"""


def _write(tmp_path, text, name="s.toml"):
    path = tmp_path / name
    path.write_text(text)
    return path


def test_shipped_sweeps_load():
    assert {"fig5_fig6.toml", "fig7.toml", "workspace_sphere.toml", "rho_sweep.toml"} <= set(
        SHIPPED
    )
    for name in SHIPPED:
        sf = load_sweep(SWEEPS / name)
        spec, chunk = sf.spec, sf.chunk_items
        assert spec.text.startswith("#") and chunk >= 1
        assert len(spec.shape) == len(spec.dims)


def test_fig5_fig6_is_the_paper_setting():
    spec = load_sweep(SWEEPS / "fig5_fig6.toml").spec
    assert spec.dims == ("actuator", "x", "y", "z") and spec.actuator == (False, True)
    assert spec.shape[1] >= 241 and spec.shape[2] >= 161 and spec.broken == 2
    np.testing.assert_array_equal(spec.target, [0.55, 0.6, 0.3])
    assert spec.axes[0].values[0] == 0.0 and spec.axes[0].values[-1] == 2.4
    assert spec.axes[1].values[-1] == 1.6 and spec.axes[2].values.tolist() == [0.3]


def test_fig7_lines():
    spec = load_sweep(SWEEPS / "fig7.toml").spec
    assert spec.dims == ("actuator", "direction", "distance")
    s = spec.axes[0].values
    assert len(s) == 101 and s[0] == -2.5 and abs(s[-1] - 2.5) < 1e-12
    np.testing.assert_allclose(np.diff(s), 0.05, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(spec.directions, axis=1), 1.0)
    assert sorted(set(spec.direction_coords["azimuth_deg"])) == [0.0, 22.5, 45.0]
    assert sorted(set(spec.direction_coords["elevation_deg"])) == [0.0, 5.0, 10.0]


def test_good_file_and_axes(tmp_path):
    sf = load_sweep(_write(tmp_path, GOOD))
    spec = sf.spec
    assert sf.chunk_items == 1 << 20  # the default
    assert spec.shape == (2, 5, 2, 1)
    np.testing.assert_allclose(spec.axes[0].values, np.linspace(0, 2.4, 5))
    assert spec.speed == 0.0 and spec.method == "exact"


def test_set_overrides(tmp_path):
    path = _write(tmp_path, GOOD)
    sets = ["grid.x.num=7", "variant.actuator=true", "params.rho=[0.03,0.04]"]
    spec = load_sweep(path, sets).spec
    assert spec.shape == (2, 1, 7, 2, 1) and spec.dims[0] == "rho"
    assert "# grid.x.num=7" in spec.text
    with pytest.raises(ConfigError, match="KEY=VALUE"):
        load_sweep(path, ["grid.x.num"])
    with pytest.raises(ConfigError, match="quote strings"):
        load_sweep(path, ["variant.method=iterative"])
    with pytest.raises(ConfigError, match="'grid.z' is a value"):
        apply_overrides({"grid": {"z": 0.3}}, ["grid.z.num=3"], "f")


BAD = [
    # (replace this, with this, expected message fragments)
    ('name = "t"', 'name = "t"\ncolour = 1', ["unknown table(s) or key(s) ['colour']"]),
    ("broken = 3", "broken = 3\nrhoo = 0.1", ["[robot] unknown key(s) ['rhoo']"]),
    ("broken = 3", "", ["[robot] missing key 'broken'"]),
    ("broken = 3", "broken = 5", ["[robot] broken", "1..4"]),
    ("broken = 3", 'broken = "3"', ["[robot] broken", "got '3'"]),
    ("y = [0.2, 0.8]", "", ["[grid] missing key 'y'"]),
    ("y = [0.2, 0.8]", "y = []", ["[grid] y", "empty list"]),
    ("y = [0.2, 0.8]", "y = { start = 1.0, stop = 0.0, step = 0.1 }", ["[grid] y", "empty range"]),
    ("y = [0.2, 0.8]", "y = { start = 0.0, stop = 1.0, num = 0 }", ["[grid] y.num", "empty range"]),
    ("y = [0.2, 0.8]", "y = { start = 0.0, stop = 1.0 }", ["[grid] y", "'num'", "'step'"]),
    ("y = [0.2, 0.8]", "y = { start = 0.0, stop = 1.0, n = 3 }", ["[grid] y", "['n']"]),
    ("y = [0.2, 0.8]", 'y = "wide"', ["[grid] y", "expected a number"]),
    ("y = [0.2, 0.8]", "y = [0.2, 0.2]", ["[grid] y", "repeated"]),
    (
        "towards = [0.55, 0.6, 0.3]",
        "towards = [3.0, 0.6, 0.3]",
        ["[direction] towards", "outside the frame", "move the safe pose"],
    ),
    ("towards = [0.55, 0.6, 0.3]", "towards = [0.5, 0.6, 1.2]", ["outside the frame"]),
    ("towards = [0.55, 0.6, 0.3]", "towards = [0.5, 0.6]", ["[direction] towards", "[x, y, z]"]),
    ("towards = [0.55, 0.6, 0.3]", "", ["[direction] give exactly one of"]),
    ("towards = [0.55, 0.6, 0.3]", "sphere = 0", ["[direction] sphere", ">= 1"]),
    ("towards = [0.55, 0.6, 0.3]", "vectors = [[0, 0, 0]]", ["zero vector"]),
    ("[direction]", '[motion]\nspeed = "fast"\n[direction]', ["[motion] speed"]),
    ("[direction]", "[variant]\nactuator = 1\n[direction]", ["[variant] actuator"]),
    ("[direction]", '[variant]\nmethod = "simplex"\n[direction]', ["[variant] method"]),
    (
        "[direction]",
        '[variant]\nmethod = "iterative"\n[direction]',
        ["iterative method always includes actuator"],
    ),
    (
        "[direction]",
        "[params]\nrho = [0.03, -0.01]\n[direction]",
        ["[params] rho = -0.01", "positive drum radius"],
    ),
    ("[direction]", "[params]\nwidth = [1, 2]\n[direction]", ["[params] unknown key(s) ['width']"]),
    ("[direction]", "[run]\nchunk_items = 0\n[direction]", ["[run] chunk_items"]),
    ("broken = 3", 'broken = 3\nfile = "nope.toml"', ["nope.toml", "cannot read"]),
    ("broken = 3", "broken = 3\nmass = -1.0", ["[robot] mass", "positive mass"]),
]


@pytest.mark.parametrize(("old", "new", "fragments"), BAD)
def test_bad_sweep_files_name_file_key_and_fix(tmp_path, old, new, fragments):
    assert old in GOOD
    path = _write(tmp_path, GOOD.replace(old, new, 1), "bad_sweep.toml")
    with pytest.raises(ConfigError) as info:
        load_sweep(path)
    msg = str(info.value)
    assert "bad_sweep.toml" in msg or "nope.toml" in msg
    for frag in fragments:
        assert frag in msg, msg


def test_grid_and_lines_are_exclusive():
    with pytest.raises(ConfigError, match="exactly one of \\[grid\\]"):
        sweep_from_dict({"robot": {"broken": 3}}, "f.toml")
    lines = {"center": [0.55, 0.6, 0.3], "azimuth_deg": 0, "elevation_deg": 0, "distance": 0}
    with pytest.raises(ConfigError, match="lines\\] center"):
        sweep_from_dict(
            {"robot": {"broken": 3}, "lines": {**lines, "center": [-1, 0.6, 0.3]}}, "f.toml"
        )
    spec = sweep_from_dict({"robot": {"broken": 0}, "lines": lines}, "f.toml").spec
    assert spec.broken is None and spec.shape == (2, 1, 1)


def test_step_axis_includes_stop():
    spec = sweep_from_dict(
        {
            "robot": {"broken": 3},
            "grid": {"x": {"start": 0.0, "stop": 0.3, "step": 0.1}, "y": 0.5, "z": 0.3},
            "direction": {"sphere": 4},
        },
        "f.toml",
    ).spec
    np.testing.assert_allclose(spec.axes[0].values, [0.0, 0.1, 0.2, 0.3])
    assert spec.dims == ("actuator", "x", "y", "z", "direction") and spec.shape[-1] == 4
