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


#: Seconds per test file in a whole run (``--durations``/junit on the 2-core CI machine,
#: 2026-12-21), for the order only: under ``-n 2 --dist loadfile`` the files are handed out in
#: collection order, so the longest go first and the short ones fill in at the end (longest
#: processing time first; alphabetical order left a 5-minute file for last). A file missing
#: here runs after these, in the usual order; the numbers need not be exact.
FILE_SECONDS = {
    "test_runs.py": 340,
    "test_recovery_redundant.py": 320,
    "test_limits_highs.py": 170,
    "test_design.py": 260,
    "test_interrupts.py": 230,
    "test_recovery.py": 220,
    "test_notebooks.py": 200,
    "test_studies.py": 180,
    "test_design_screen.py": 165,
    "test_limits_grad.py": 160,
    "test_limits_speed.py": 140,
    "test_sweep.py": 127,
    "test_verdict.py": 116,
    "test_float32.py": 110,
    "test_redundant.py": 105,
    "test_transforms.py": 67,
}


def pytest_collection_modifyitems(config, items):
    def weight(item):
        return -FILE_SECONDS.get(item.path.name, 0)

    items.sort(key=weight)  # stable: the order within a file, and of the rest, is kept
