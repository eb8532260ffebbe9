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
#: collection order (xdist's reordering by test count is off, below), so the longest go first
#: and the short ones fill in at the end (longest processing time first). The numbers need not
#: be exact; a file missing here runs with the short ones.
FILE_SECONDS = {
    "test_runs.py": 300,
    "test_recovery_redundant.py": 290,
    "test_design.py": 220,
    "test_interrupts.py": 180,
    "test_recovery.py": 170,
    "test_limits_highs.py": 145,
    "test_studies.py": 140,
    "test_verdict.py": 130,
    "test_sweep.py": 120,
    "test_limits_grad.py": 110,
    "test_float32.py": 100,
    "test_limits_speed.py": 100,
    "test_redundant.py": 80,
    "test_transforms.py": 70,
}
#: Files that load programs the files above compile (the session's compilation cache): they go
#: after those, before the short files. test_design_screen's fixture takes 33 s after
#: test_design and 121-165 s beside it; the notebooks run the paper case (test_recovery) and
#: the design problem of test_design.
AFTER = ("test_notebooks.py", "test_design_screen.py")


def pytest_configure(config):
    # pytest-xdist hands out files by their number of tests unless told to keep the order.
    if hasattr(config.option, "loadscopereorder"):
        config.option.loadscopereorder = False


def pytest_collection_modifyitems(config, items):
    def key(item):
        name = item.path.name
        if name in AFTER:
            return (1, AFTER.index(name))
        return (0 if name in FILE_SECONDS else 2, -FILE_SECONDS.get(name, 0))

    items.sort(key=key)  # stable: the order within a file, and of the rest, is kept
