"""masked_map: the event-driven evaluation of the batch rollout equals vmap-then-select, for
any mask (none, some, all; either batch axis; blocks that do not divide the batch), under jit,
and jax.grad (reverse) and jax.jvp (forward) go through it (blocks in groups: 13 blocks of 1
in 4 groups, one not full). tiled_vmap equals vmap for batches
that tiles divide and that they do not (the last tile overlapping), under jit, grad, jvp and
vmap."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxcable.batching import computed_once, masked_map, tiled_vmap


def _fn(x, y):
    return {"a": jnp.sin(x) * y[0], "b": jnp.cumsum(y) + x}


def _reference(mask, x, y, default):
    out = jax.vmap(_fn)(x, y)
    return jax.tree_util.tree_map(
        lambda r, d: jnp.where(mask.reshape(mask.shape + (1,) * (r.ndim - 1)), r, d), out, default
    )


@pytest.mark.parametrize("block", [1, 3, 8, 13])
@pytest.mark.parametrize("share", [0.0, 0.1, 0.6, 1.0])
def test_equals_vmap_then_select(block, share):
    rng = np.random.default_rng(int(100 * share) + block)
    n = 13
    x, y = jnp.asarray(rng.normal(size=n)), jnp.asarray(rng.normal(size=(n, 4)))
    mask = jnp.asarray(rng.random(n) < share)
    default = {"a": jnp.full(n, -1.0), "b": jnp.zeros((n, 4))}
    got = jax.jit(lambda m, x_, y_: masked_map(_fn, m, (x_, y_), default, block))(mask, x, y)
    want = _reference(mask, x, y, default)
    for k in want:
        np.testing.assert_array_equal(np.asarray(got[k]), np.asarray(want[k]))


def test_batch_axis_last():
    rng = np.random.default_rng(0)
    n = 10
    x, y = jnp.asarray(rng.normal(size=n)), jnp.asarray(rng.normal(size=(4, n)))
    mask = jnp.asarray(rng.random(n) < 0.5)
    default = {"a": jnp.zeros(n), "b": jnp.zeros((4, n))}
    got = masked_map(_fn, mask, (x, y), default, 4, axis=-1)
    want = _reference(mask, x, y.T, {"a": default["a"], "b": default["b"].T})
    np.testing.assert_array_equal(np.asarray(got["a"]), np.asarray(want["a"]))
    np.testing.assert_array_equal(np.asarray(got["b"]).T, np.asarray(want["b"]))


def test_gradients_go_through_it():
    rng = np.random.default_rng(1)
    n = 9
    x, y = jnp.asarray(rng.normal(size=n)), jnp.asarray(rng.normal(size=(n, 4)))
    mask = jnp.asarray(rng.random(n) < 0.5)
    default = {"a": jnp.zeros(n), "b": jnp.zeros((n, 4))}

    def loss(x_, y_, f):
        out = f(mask, x_, y_)
        return jnp.sum(out["a"] ** 2) + jnp.sum(out["b"] * out["b"])

    def ours(m, x_, y_):
        return masked_map(_fn, m, (x_, y_), default, 4)

    def ref(m, x_, y_):
        return _reference(m, x_, y_, default)

    g = jax.grad(lambda a, b: loss(a, b, ours), argnums=(0, 1))(x, y)
    g_ref = jax.grad(lambda a, b: loss(a, b, ref), argnums=(0, 1))(x, y)
    for a, b in zip(g, g_ref, strict=True):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-12, atol=1e-14)
    tangent = (jnp.ones(n), jnp.zeros((n, 4)))
    _, t = jax.jvp(lambda a, b: loss(a, b, ours), (x, y), tangent)
    _, t_ref = jax.jvp(lambda a, b: loss(a, b, ref), (x, y), tangent)
    np.testing.assert_allclose(float(t), float(t_ref), rtol=1e-12)
    # Masked-out samples get no gradient (their result is the default).
    assert np.all(np.asarray(g[0])[~np.asarray(mask)] == 0)


def test_bad_arguments():
    with pytest.raises(ValueError, match="axis"):
        masked_map(_fn, jnp.ones(3, bool), (jnp.ones(3), jnp.ones((3, 4))), {}, 1, axis=1)
    with pytest.raises(ValueError, match="block"):
        masked_map(_fn, jnp.ones(3, bool), (jnp.ones(3), jnp.ones((3, 4))), {}, 5)


def _sample(x, y):
    # Divisions and square roots with several users: the work XLA splits into many loops.
    s = jnp.sqrt(x * x + y @ y)
    return {"a": x / s + jnp.sin(y[0]) / s, "b": y * s, "ok": s > 1.0}


@pytest.mark.parametrize("n", [1, 6, 7, 12, 25])
def test_tiles_equal_vmap(n):
    rng = np.random.default_rng(n)
    x, y = jnp.asarray(rng.normal(size=n)), jnp.asarray(rng.normal(size=(n, 3)))
    want = jax.vmap(_sample)(x, y)
    # Tiles of at most 6: one tile, tiles that divide the batch, a last tile overlapping.
    for f in (
        lambda a, b: tiled_vmap(_sample, (a, b), 6),
        jax.jit(lambda a, b: tiled_vmap(_sample, (a, b), 6)),
    ):
        got = f(x, y)
        assert jax.tree_util.tree_structure(got) == jax.tree_util.tree_structure(want)
        for k in want:
            assert got[k].shape == want[k].shape and got[k].dtype == want[k].dtype
            np.testing.assert_allclose(np.asarray(got[k]), np.asarray(want[k]), rtol=1e-14)


def test_tiles_see_each_sample_once_in_the_result():
    # A kernel that returns its sample's index: every position holds its own index, also in
    # the overlap of the last tile.
    n = 23
    idx = jnp.arange(n)
    got = tiled_vmap(lambda i: i * 2, (idx,), 5)
    np.testing.assert_array_equal(np.asarray(got), 2 * np.arange(n))


def test_transforms_go_through_the_tiles():
    rng = np.random.default_rng(3)
    n = 17
    x, y = jnp.asarray(rng.normal(size=n)), jnp.asarray(rng.normal(size=(n, 3)))

    def loss(f, a, b):
        out = f(_sample, (a, b))
        return jnp.sum(out["a"] ** 2) + jnp.sum(jnp.cos(out["b"]))

    def tiles(fn, args):
        return tiled_vmap(fn, args, 4)

    def plain(fn, args):
        return jax.vmap(fn)(*args)

    g = jax.grad(lambda a, b: loss(tiles, a, b), argnums=(0, 1))(x, y)
    g_ref = jax.grad(lambda a, b: loss(plain, a, b), argnums=(0, 1))(x, y)
    for a, b in zip(g, g_ref, strict=True):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-12)
    # The overlap's first copy is overwritten: its samples get their gradient once, not twice.
    assert np.all(np.asarray(g[0]) != 0)
    tangent = (jnp.ones(n), jnp.zeros((n, 3)))
    _, t = jax.jvp(lambda a, b: loss(tiles, a, b), (x, y), tangent)
    _, t_ref = jax.jvp(lambda a, b: loss(plain, a, b), (x, y), tangent)
    np.testing.assert_allclose(float(t), float(t_ref), rtol=1e-12)
    # Over a batch of batches (the loop under vmap).
    xs, ys = jnp.stack([x, 2 * x]), jnp.stack([y, -y])
    got = jax.vmap(lambda a, b: tiled_vmap(_sample, (a, b), 4))(xs, ys)
    want = jax.vmap(jax.vmap(_sample))(xs, ys)
    np.testing.assert_allclose(np.asarray(got["a"]), np.asarray(want["a"]), rtol=1e-14)
    with pytest.raises(ValueError, match="tile"):
        tiled_vmap(_sample, (x, y), 0)


def test_computed_once_is_the_value_and_survives_xla():
    """:func:`computed_once` returns its tree (values, derivatives, under ``jit`` and an outer
    ``vmap``), and XLA keeps its branch: the compiled program still holds the conditional
    (were it folded away, the consumers would fuse the producers in again)."""
    x = jnp.linspace(-1.0, 2.0, 12).reshape(3, 4)

    def f(x, t):
        y = computed_once({"a": jnp.sin(x) * 2.0 + x, "b": x > 0}, t >= 0)
        return jnp.sum(y["a"] * y["b"]) + jnp.max(y["a"])

    def plain(x):
        a = jnp.sin(x) * 2.0 + x
        return jnp.sum(a * (x > 0)) + jnp.max(a)

    t = jnp.asarray(0.25)
    np.testing.assert_array_equal(np.asarray(jax.jit(f)(x, t)), np.asarray(jax.jit(plain)(x)))
    np.testing.assert_allclose(
        np.asarray(jax.grad(f)(x, t)), np.asarray(jax.grad(plain)(x)), rtol=1e-15
    )
    np.testing.assert_allclose(
        np.asarray(jax.vmap(f, in_axes=(0, None))(x, t)),
        np.asarray(jax.vmap(plain)(x)),
        rtol=1e-15,
    )
    hlo = jax.jit(f).lower(x, t).compile().as_text()
    assert "conditional(" in hlo, "XLA folded the branch of computed_once away"
