"""Robot model: factory, PyTree leaves, validation, TOML files."""

import dataclasses
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxcable as jc

ROOT = Path(__file__).resolve().parents[1]
PAPER_TOML = ROOT / "sweeps" / "robots" / "paper.toml"


def test_paper_robot_table1(paper):
    np.testing.assert_allclose(paper.anchors[2], [2.4, 1.6, 1.0])  # paper cable 3 = index 2
    assert paper.n_cables == 4
    assert float(paper.mass) == 3.0
    np.testing.assert_allclose(paper.rho, 0.04)
    np.testing.assert_allclose(paper.c_min, -2.0)
    for name in jc.model.PER_CABLE_FIELDS:
        assert getattr(paper, name).shape == (4,)


def test_every_float_is_a_leaf(paper):
    leaves = jax.tree_util.tree_leaves(paper)
    assert len(leaves) == len(dataclasses.fields(paper))
    assert all(jnp.issubdtype(x.dtype, jnp.floating) for x in leaves)


def test_grad_through_factory_reaches_every_override():
    def f(rho, mass, jm):
        rob = jc.paper_robot(rho=rho, mass=mass, jm=jm)
        return jnp.sum(rob.rho * rob.mass + rob.jm)

    g = jax.grad(f, argnums=(0, 1, 2))(0.04, 3.0, 5e-4)
    np.testing.assert_allclose(g, (12.0, 0.16, 4.0))


def test_per_cable_arrays_and_replace(paper):
    rob = paper.replace(rho=[0.03, 0.04, 0.05, 0.06])
    np.testing.assert_allclose(rob.rho, [0.03, 0.04, 0.05, 0.06])
    with pytest.raises(ValueError, match=r"rho: expected a scalar or one value per cable"):
        paper.replace(rho=[0.03, 0.04])
    with pytest.raises(TypeError, match="unknown robot field"):
        paper.replace(radius=1.0)
    with pytest.raises(TypeError, match="unknown override"):
        jc.paper_robot(radius=1.0)


@pytest.mark.parametrize(
    "override, message",
    [
        (dict(mass=0.0), r"mass: expected a positive mass"),
        (dict(rho=-0.01), r"rho: expected a positive drum radius"),
        (dict(tau_min=60.0), r"tau_min: expected tau_min <= tau_max"),
        (dict(c_min=2.0), r"c_min: expected c_min < c_max"),
        (dict(anchors=[[0, 0, 1], [1, 0, 1]]), r"at least 3 cables"),
        (dict(anchors=[[0, 0, 1], [1, 0, 1], [0, 0, 1]]), r"anchors 0 and 2 .* coincide"),
        (dict(gravity=[0, -9.81]), r"gravity: expected shape \(3,\)"),
        (dict(jm=float("nan")), r"jm: expected finite values"),
    ],
)
def test_bad_values_are_named(override, message):
    with pytest.raises(ValueError, match=message):
        jc.paper_robot(**override)


def test_load_paper_toml_equals_factory(paper):
    rob = jc.load_robot(PAPER_TOML)
    for f in dataclasses.fields(rob):
        np.testing.assert_allclose(getattr(rob, f.name), getattr(paper, f.name))


def _write(tmp_path, text):
    path = tmp_path / "robot.toml"
    path.write_text(text)
    return path


def _variant(replace_from, replace_to):
    text = PAPER_TOML.read_text()
    assert replace_from in text
    return text.replace(replace_from, replace_to)


@pytest.mark.parametrize(
    "old, new, message",
    [
        ("mass = 3.0", "", r"\[robot\] missing key 'mass'"),
        ("mass = 3.0", "mass = 3.0\nmas = 2", r"\[robot\] unknown key\(s\) \['mas'\]"),
        ("mass = 3.0", "mass = -3.0", r"\[robot\] mass: expected a positive mass"),
        ("rho = 0.04", "rho = 0.0", r"\[actuator\] rho: expected a positive drum radius"),
        ("tau_min = 5.0", "tau_min = 55.0", r"\[robot\] tau_min: expected tau_min <= tau_max"),
        ("c_min = -2.0", "c_min = 3.0", r"\[actuator\] c_min: expected c_min < c_max"),
        ("mass = 3.0", 'mass = "heavy"', r"\[robot\] mass: expected a number"),
        ("[2.4, 1.6, 1.0],  # cable 3", "[2.4, 1.6],", r"\[robot\] anchors"),
        ("[2.4, 1.6, 1.0],  # cable 3", "[0.0, 0.0, 1.0],", r"anchors 0 and 2 .* coincide"),
        ("[actuator]", "[actuators]", r"unknown key\(s\) \['actuators'\]"),
    ],
)
def test_bad_robot_file_names_file_and_key(tmp_path, old, new, message):
    path = _write(tmp_path, _variant(old, new))
    with pytest.raises(jc.ConfigError, match=message) as info:
        jc.load_robot(path)
    assert str(path) in str(info.value)


def test_three_cable_file_rejected(tmp_path):
    text = _variant("    [0.0, 1.6, 1.0],  # cable 4\n", "")
    text = text.replace("    [2.4, 1.6, 1.0],  # cable 3\n", "")
    with pytest.raises(jc.ConfigError, match="at least 3 cables"):
        jc.load_robot(_write(tmp_path, text))


def test_unreadable_and_invalid_toml(tmp_path):
    with pytest.raises(jc.ConfigError, match="cannot read"):
        jc.load_robot(tmp_path / "missing.toml")
    with pytest.raises(jc.ConfigError, match="not valid TOML"):
        jc.load_robot(_write(tmp_path, "[robot\nmass = 1"))
