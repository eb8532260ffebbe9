"""masked_map: the event-driven evaluation of the batch rollout equals vmap-then-select, for
any mask (none, some, all; either batch axis; blocks that do not divide the batch), under jit,
and jax.grad (reverse) and jax.jvp (forward) go through it."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxcable.batching import masked_map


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
