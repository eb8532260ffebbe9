"""Test settings: float64, strict rank promotion, shared robots and layouts."""

import jax
import pytest

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_numpy_rank_promotion", "raise")

import jaxcable as jc  # noqa: E402


@pytest.fixture
def paper():
    return jc.paper_robot()
