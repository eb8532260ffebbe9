r"""The README's failure-study block, recomputed (too slow for the test suite: ~5 minutes on a
2-core machine): `sweeps/failure_study.toml` (10,000 states x 3 variants), the line alone
(`sweeps/failure_study_towards_sp.toml`, 2,000 x 2) and the paper case inside a batch, then the
block and the intro's headline compared with the README. Exit 1 if the README differs (then
run `jaxcable figures`).

    .venv/bin/python benchmarks/readme_study.py
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

from jaxcable.io.store import decode_planning  # noqa: E402
from jaxcable.io.study_file import load_study  # noqa: E402
from jaxcable.report.comparison import headline_markdown, study_summary  # noqa: E402
from jaxcable.report.figures import (  # noqa: E402
    HEADLINE_BLOCK,
    STUDY_BLOCK,
    replace_block,
    study_block,
)
from jaxcable.studies import compute  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
SWEEPS = ROOT / "sweeps"


def main() -> int:
    t0 = time.perf_counter()
    sf = load_study(SWEEPS / "failure_study.toml")
    ds = decode_planning(compute(sf.spec, sf.chunk_states))
    summary = study_summary(ds)
    block = study_block(SWEEPS, summary)
    head = headline_markdown(summary)
    readme = (ROOT / "README.md").read_text()
    ok = replace_block(readme, block, STUDY_BLOCK) == readme
    ok &= replace_block(readme, head, HEADLINE_BLOCK) == readme
    print(
        f"README failure-study block recomputed in {time.perf_counter() - t0:.0f} s: "
        f"{'matches' if ok else 'DIFFERS (run `jaxcable figures`)'}"
    )
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
