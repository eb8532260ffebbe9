"""Failure-study states with ``direction = "towards_sp"``: velocities along ``sp - r`` with the
speeds drawn as for the other rules, zero velocity at the SP, one-line errors for a bad
direction, and the shipped study file. Fast: no rollouts."""

from pathlib import Path

import numpy as np
import pytest

from jaxcable.errors import ConfigError, InputError
from jaxcable.io.study_file import load_study, study_from_dict
from jaxcable.io.toml import read_toml
from jaxcable.studies.states import DIRECTIONS, Interval, Levels, StateSampling, towards

ROOT = Path(__file__).resolve().parent.parent
SWEEPS = ROOT / "sweeps"
TOWARDS = SWEEPS / "failure_study_towards_sp.toml"
SMALL = SWEEPS / "failure_study_small.toml"
SP = {
    0: np.array([1.85, 1.0, 0.3]),
    1: np.array([0.55, 1.0, 0.3]),
    2: np.array([0.55, 0.6, 0.3]),
    3: np.array([1.85, 0.6, 0.3]),
}


def _sampling(**kw):
    base = dict(
        x=Interval(0.2, 2.2),
        y=Interval(0.2, 1.4),
        z=Levels((0.3, 0.5)),
        speed=Interval(0.0, 1.0),
        direction="towards_sp",
        time=Levels((0.3,)),
        broken=(0, 1, 2, 3),
        count=200,
        seed=7,
    )
    return StateSampling(**{**base, **kw})


def _assert_towards_sp(states, speeds):
    d = states.sp - states.r_fail
    v = states.v_fail
    np.testing.assert_allclose(np.linalg.norm(v, axis=1), speeds, rtol=1e-12, atol=1e-15)
    # Parallel (cross product zero) and pointing at the SP (positive dot product).
    np.testing.assert_allclose(np.cross(v, d), 0.0, atol=1e-12)
    moving = speeds > 1e-9
    assert np.all(np.einsum("ij,ij->i", v, d)[moving] > 0)
    unit = d / np.linalg.norm(d, axis=1, keepdims=True)
    np.testing.assert_allclose(v[moving], speeds[moving, None] * unit[moving], atol=1e-12)


@pytest.mark.parametrize("sampling", ["quasi", "random"])
def test_towards_sp_keeps_the_drawn_speeds(paper, sampling):
    """In a box the uniforms are the same for every direction rule: positions, cables, times
    and speeds are those of the sphere study; only the directions point at the SP."""
    to_sp = _sampling(sampling=sampling, region="box").generate(paper, SP)
    sphere = _sampling(sampling=sampling, region="box", direction="sphere").generate(paper, SP)
    assert to_sp.n == 200
    for name in ("r_fail", "t_fail", "broken", "sp"):
        np.testing.assert_array_equal(getattr(to_sp, name), getattr(sphere, name))
    speeds = np.linalg.norm(sphere.v_fail, axis=1)
    _assert_towards_sp(to_sp, speeds)
    np.testing.assert_array_equal(to_sp.sp, np.stack([SP[int(b)] for b in to_sp.broken]))


def test_towards_sp_in_the_nominal_workspace(paper):
    states = _sampling().generate(paper, SP)
    assert states.n == 200 and states.in_workspace.all()
    assert set(states.broken.tolist()) == {0, 1, 2, 3}
    speeds = np.linalg.norm(states.v_fail, axis=1)
    assert 0.0 <= speeds.min() and speeds.max() <= 1.0
    _assert_towards_sp(states, speeds)


def test_towards_sp_on_a_grid_and_zero_velocity_at_the_sp(paper):
    grid = _sampling(
        sampling="grid",
        region="box",
        x=Levels((0.55, 1.2, 1.85)),
        y=Levels((1.0,)),
        z=Levels((0.3, 0.5)),
        speed=Levels((0.25, 0.5)),
        broken=(0, 1),
    ).generate(paper, SP)
    assert grid.n == 2 * 2 * 3 * 2  # cables x z x x x speeds (one direction level)
    at_sp = np.all(grid.r_fail == grid.sp, axis=1)
    assert at_sp.sum() == 4  # each cable's SP at both speeds
    np.testing.assert_array_equal(grid.v_fail[at_sp], 0.0)
    speeds = np.where(at_sp, 0.0, np.tile([0.25, 0.5], grid.n // 2))
    _assert_towards_sp(grid.take(~at_sp), speeds[~at_sp])


def test_towards_unit_vectors():
    r = np.array([[0.0, 0.0, 0.0], [1.0, 1.0, 1.0], [1.0, 2.0, 3.0]])
    sp = np.array([[3.0, 0.0, 4.0], [1.0, 1.0, 1.0], [1.0, 2.0, 3.0 + 1e-13]])
    d = towards(r, sp)
    np.testing.assert_allclose(d[0], [0.6, 0.0, 0.8])
    np.testing.assert_array_equal(d[1:], 0.0)  # zero length (or below 1e-12 m): no direction


def test_sampling_rejects_a_bad_direction_in_one_line():
    with pytest.raises(InputError) as err:
        _sampling(direction="towards")
    msg = str(err.value)
    assert "\n" not in msg and msg.startswith("direction:")
    assert all(d in msg for d in DIRECTIONS) and "'towards'" in msg
    # A grid takes "towards_sp" but not the random rules.
    grid = _sampling(sampling="grid", direction="sphere", x=Levels((1.0,)), y=Levels((1.0,)))
    with pytest.raises(InputError, match=r'^direction: a grid needs .*"towards_sp"') as err:
        grid.generate(None, SP)
    assert "\n" not in str(err.value)


def _small_with(direction: str) -> dict:
    data, _ = read_toml(SMALL)
    data["states"]["direction"] = direction
    return data


def test_study_file_rejects_a_bad_direction_in_one_line():
    with pytest.raises(ConfigError) as err:
        study_from_dict(_small_with("diagonal"), "study.toml", base_dir=SWEEPS)
    msg = str(err.value)
    assert "\n" not in msg
    assert msg.startswith("study.toml: [states] direction: expected ")
    assert '"sphere", "horizontal", "towards_sp" or [[dx, dy, dz], ...]' in msg
    assert msg.endswith("got 'diagonal'")
    # The same through an override names the override.
    with pytest.raises(ConfigError) as err:
        load_study(TOWARDS, ["states.direction='to_sp'"])
    msg = str(err.value)
    assert "\n" not in msg and msg.startswith("--set states.direction=")
    assert '"towards_sp"' in msg and "'to_sp'" in msg


def test_shipped_towards_sp_study_loads():
    assert TOWARDS.resolve().parent == (ROOT / "jaxcable" / "examples").resolve()
    loaded = load_study(TOWARDS)
    spec = loaded.spec
    assert loaded.sampling.direction == "towards_sp"
    assert spec.name == "failure_study_towards_sp" and "towards the SP" in spec.description
    assert spec.shape == (2, 2000) and spec.states.in_workspace.all()
    assert tuple(spec.planning) == ("actuator", "no_actuator")
    assert sorted(set((spec.states.broken + 1).tolist())) == [1, 2, 3, 4]
    speeds = np.linalg.norm(spec.states.v_fail, axis=1)
    assert speeds.max() <= 1.0
    _assert_towards_sp(spec.states, speeds)
    # Everything but the direction rule, the count, seed, variants and labels is the big
    # study's (sweeps/failure_study.toml).
    big, _ = read_toml(SWEEPS / "failure_study.toml")
    mine, _ = read_toml(TOWARDS)
    for data in (big, mine):
        data.pop("name"), data.pop("description"), data.pop("planning"), data.pop("run")
        for k in ("direction", "count", "seed"):
            data["states"].pop(k)
    assert big == mine


# --------------------------------------------------------------------------- rows on demand

from jaxcable.studies.states import BLOCK_STATES, quasi_random, state_columns  # noqa: E402

#: Row ranges across the block edge (65,536) and at both ends of a study of 68,000 states.
_BOUNDS = [(0, 1), (0, 2048), (4095, 6143), (BLOCK_STATES - 1, BLOCK_STATES + 1), (67_999, 68_000)]


def _assert_rows_equal(part, whole, rows):
    for name in ("r_fail", "v_fail", "t_fail", "broken", "sp", "in_workspace"):
        got, want = np.asarray(getattr(part, name)), np.asarray(getattr(whole, name))[rows]
        assert got.dtype == want.dtype, name
        np.testing.assert_array_equal(got, want, err_msg=name)  # bitwise (no tolerance)


@pytest.mark.parametrize("region", ["box", "workspace"])
@pytest.mark.parametrize("sampling", ["quasi", "random"])
def test_rows_from_the_spec_alone_equal_the_whole_table(paper, sampling, region):
    """Each chunk's states, made by a fresh object from the spec alone, are bitwise the rows of
    the whole table, across the block edge; a smaller count gives the first rows."""
    spec = _sampling(sampling=sampling, region=region, direction="sphere", count=68_000)
    whole = spec.generate(paper, SP)
    assert whole.n == 68_000
    fresh = spec.lazy(paper, SP)  # made again, block by block, in another order
    for lo, hi in reversed(_BOUNDS):
        _assert_rows_equal(fresh.rows(lo, hi), whole, slice(lo, hi))
    idx = np.array([67_999, 3, BLOCK_STATES, 3, 40_000])
    _assert_rows_equal(fresh.take(idx), whole, idx)
    small = _sampling(sampling=sampling, region=region, direction="sphere", count=300)
    _assert_rows_equal(small.generate(paper, SP), whole, slice(0, 300))
    if region == "box":  # the stream of 0.3 row for row, blocks or not
        u = (
            quasi_random(68_000, 8, 7)
            if sampling == "quasi"
            else np.random.default_rng([7, 0]).random((68_000, 8))
        )
        np.testing.assert_array_equal(whole.r_fail, spec._from_uniform(u, SP)["r_fail"])
    else:  # blocks draw different candidates: no state twice
        assert len(np.unique(whole.r_fail, axis=0)) == whole.n
        assert whole.in_workspace.all()


def test_grid_rows_equal_the_whole_grid(paper):
    grid = _sampling(
        sampling="grid",
        x=Interval(-0.2, 2.6, 9),
        y=Interval(-0.2, 1.8, 7),
        z=Levels((0.3, 0.5)),
        speed=Levels((0.0, 0.5)),
    )
    whole = grid.generate(paper, SP)
    assert whole.n == 4 * 2 * 7 * 9 * 2 and 0 < whole.in_workspace.sum() < whole.n
    for lo, hi in [(0, 1), (5, 77), (whole.n - 3, whole.n)]:
        _assert_rows_equal(grid.lazy(paper, SP).rows(lo, hi), whole, slice(lo, hi))
    cols = state_columns(grid.lazy(paper, SP), 5, 77)
    np.testing.assert_array_equal(cols["state"], np.arange(5, 77))
    np.testing.assert_array_equal(cols["broken"], whole.broken[5:77] + 1)


def test_quasi_blocks_continue_their_own_sequence():
    a = quasi_random(4096, 8, seed=3, block=5)
    np.testing.assert_array_equal(quasi_random(10, 8, seed=3, start=100, block=5), a[100:110])
    assert not np.array_equal(a, quasi_random(4096, 8, seed=3))
    counts = np.stack([np.histogram(a[:, j], bins=64, range=(0, 1))[0] for j in range(8)])
    assert np.abs(counts - 64).max() <= 3  # as even as block 0 (test_studies)


def test_a_huge_study_is_made_on_demand(paper):
    """2e8 states: the spec, its checks and fingerprint and the last rows need no table."""
    spec = _sampling(count=200_000_000)
    states = spec.lazy(paper, SP)
    last = states.rows(states.n - 5, states.n)
    assert last.n == 5 and last.in_workspace.all()
    assert states.in_workspace.shape == (200_000_000,) and states.in_workspace.strides == (0,)
    assert states.digest() != _sampling(count=200_000_000, seed=8).lazy(paper, SP).digest()
    # Pickled (Dask workers, shards) without its blocks, the same rows.
    import pickle

    again = pickle.loads(pickle.dumps(states))
    assert len(pickle.dumps(states)) < 100_000
    _assert_rows_equal(again.rows(states.n - 5, states.n), last, slice(None))
