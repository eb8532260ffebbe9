"""Compile options of the rollout programs (jaxcable.xla): set at the top level, a plain jit
inside a caller's trace (where JAX refuses them), only for the jaxlib versions measured."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxcable as jc
from jaxcable import xla
from jaxcable.design import sensitivity, tune
from jaxcable.recovery import rollout


@pytest.mark.parametrize("version", [(0, 9), (0, 11), (1, 0), None])
def test_no_options_outside_the_measured_jaxlib_versions(version, monkeypatch):
    # XLA refuses an option it does not know: none is set where not measured (None: the
    # installed version, here an unreadable one).
    monkeypatch.setattr(xla, "_jaxlib_version", lambda: None)
    assert xla.rollout_options(version) == {}


def test_options_on_the_measured_versions():
    assert xla.rollout_options((0, 10)) == {"xla_cpu_use_fusion_emitters": False}


def test_top_level_with_options_nested_plain_and_both_agree():
    def fn(x, n):
        return jnp.sum(jnp.sin(x) ** n)

    f = xla.jit_rollout(fn, static_argnames=("n",))
    x = jnp.linspace(0.0, 1.0, 7)
    top = f(x, n=3)  # the installed jaxlib accepts the options (or there are none)
    assert f._tuned._cache_size() == 1
    if xla.ROLLOUT_OPTIONS:
        assert f._plain._cache_size() == 0 and f._cache_size() == 1
    # Inside the caller's jit, grad and vmap: the plain jit, inlined (no error from JAX).
    nested = jax.jit(lambda y: f(y, n=3))(x)
    grad = jax.grad(lambda y: f(y, n=3))(x)
    batched = jax.vmap(lambda y: f(y, n=3))(jnp.stack([x, 2 * x]))
    np.testing.assert_allclose(float(nested), float(top), rtol=1e-13)
    np.testing.assert_allclose(grad, 3 * np.sin(x) ** 2 * np.cos(x), rtol=1e-12)
    np.testing.assert_allclose(float(batched[0]), float(top), rtol=1e-13)
    assert f.lower(x, n=3).compile() is not None
    assert f.__name__ == "fn" and f.__wrapped__ is fn


def test_the_rollout_programs_use_them():
    for fn in (jc.simulate, rollout.rollout, rollout._sharded, rollout._line_rollout):
        assert isinstance(fn, xla._RolloutJit), fn
    # The tuning and sensitivity programs are built per call (their modules use jit_rollout).
    for module in (tune, sensitivity):
        assert module.jit_rollout is xla.jit_rollout
