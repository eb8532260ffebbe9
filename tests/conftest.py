"""Test settings: float64, strict rank promotion, a compilation cache shared by the session
(its xdist workers and subprocesses included), shared robots and layouts."""

import os
import tempfile

import jax
import pytest

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_numpy_rank_promotion", "raise")
# One persistent compilation cache for the whole session: the CLI subprocesses of the tests
# (which read JAXCABLE_CACHE_DIR) and this process reuse each other's compiled programs. Fresh
# per session unless the caller sets it, so a test never depends on an earlier run.
# Under pytest-xdist every worker imports this file itself: the workers of one run share the
# run's folder (named by its test-run id), so a program compiled by one is loaded by the other.
_RUN = os.environ.get("PYTEST_XDIST_TESTRUNUID")
if _RUN:
    _SHARED = os.path.join(tempfile.gettempdir(), f"jaxcable-cache-{_RUN}")
    os.makedirs(_SHARED, exist_ok=True)
else:
    _SHARED = tempfile.mkdtemp(prefix="jaxcable-cache-")
_CACHE = os.environ.setdefault("JAXCABLE_CACHE_DIR", _SHARED)
jax.config.update("jax_compilation_cache_dir", _CACHE)
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)

import jaxcable as jc  # noqa: E402


@pytest.fixture
def paper():
    return jc.paper_robot()
