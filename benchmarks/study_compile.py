r"""Compile and run time of a small failure study for one tree (the importable `jaxcable`):
`sweeps/failure_study_small.toml` (48 states x 3 planning variants), cold (no compilation
cache), in a fresh process. Run it once per tree, one after the other, e.g.

    git worktree add /tmp/v02 8043bf6
    PYTHONPATH=/tmp/v02 .venv/bin/python benchmarks/study_compile.py
    .venv/bin/python benchmarks/study_compile.py

Prints the time to the first result of each variant (0.2 compiles every variant: the planning
variant was static; 0.3 compiles the study once: the variant is data) and the whole study
computed again in the same process (warm: compiled, no start-up).
"""

import json
import time
from pathlib import Path

t_start = time.perf_counter()
import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)
import jaxcable as jc  # noqa: E402
from jaxcable.io.study_file import load_study  # noqa: E402
from jaxcable.studies import compute  # noqa: E402

small = Path(__file__).resolve().parent.parent / "sweeps" / "failure_study_small.toml"
t_import = time.perf_counter() - t_start
loaded = load_study(small)
t = time.perf_counter()
ds = compute(loaded.spec, loaded.chunk_states)
cold = time.perf_counter() - t
t = time.perf_counter()
compute(loaded.spec, loaded.chunk_states)
warm = time.perf_counter() - t
clean = {p: int(ds["clean"].isel(planning=i).sum()) for i, p in enumerate(loaded.spec.planning)}
print(
    json.dumps(
        {
            "tree": jc.__file__,
            "import_s": round(t_import, 1),
            "cold_study_s": round(cold, 1),
            "warm_study_s": round(warm, 2),
            "clean": clean,
        }
    )
)
