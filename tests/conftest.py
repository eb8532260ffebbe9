"""Test settings: float64, strict rank promotion, a compilation cache shared by the session
(its xdist workers and subprocesses included), shared robots and layouts."""

import os
import shutil
import tempfile

import jax
import pytest

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_numpy_rank_promotion", "raise")
# One persistent compilation cache for the whole session: the CLI subprocesses of the tests
# (which read JAXCABLE_CACHE_DIR) and this process reuse each other's compiled programs. Fresh
# per session unless the caller sets it, so a test never depends on an earlier run.
# Under pytest-xdist the controller imports this file first and makes the folder; its workers
# inherit JAXCABLE_CACHE_DIR (they are started after), so a program compiled by one worker is
# loaded by the other. The process that made the folder removes it at the end (our own files).
_CACHE = os.environ.get("JAXCABLE_CACHE_DIR")
_MADE = not _CACHE
if _MADE:
    _CACHE = tempfile.mkdtemp(prefix="jaxcable-cache-")
    os.environ["JAXCABLE_CACHE_DIR"] = _CACHE
jax.config.update("jax_compilation_cache_dir", _CACHE)
# Every program, the small ones too: the CLI subprocesses, notebook kernels and Dask workers of
# the tests each compiled the same few dozen small programs (0.01-0.5 s each) again.
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)

import jaxcable as jc  # noqa: E402


@pytest.fixture
def paper():
    return jc.paper_robot()


def pytest_sessionfinish(session, exitstatus):
    if _MADE:  # the folder this process made for the session (xdist: the controller's)
        shutil.rmtree(_CACHE, ignore_errors=True)
