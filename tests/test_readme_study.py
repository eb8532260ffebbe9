"""The README's failure-study block is what a fresh run of `sweeps/failure_study.toml` gives
(10,000 states x 3 planning variants, ~2 minutes: the suite's biggest single test)."""

from pathlib import Path

import pytest

from jaxcable.io.store import decode_planning
from jaxcable.io.study_file import load_study
from jaxcable.report.comparison import headline_markdown, study_summary
from jaxcable.report.figures import HEADLINE_BLOCK, STUDY_BLOCK, replace_block, study_block
from jaxcable.studies import compute

ROOT = Path(__file__).resolve().parent.parent
SWEEPS = ROOT / "sweeps"


@pytest.mark.slow
def test_readme_failure_study_block_matches_a_fresh_study():
    sf = load_study(SWEEPS / "failure_study.toml")
    assert sf.spec.states.n >= 10_000 and len(sf.spec.planning) == 3
    ds = decode_planning(compute(sf.spec, sf.chunk_states))
    summary = study_summary(ds)
    block = study_block(SWEEPS, summary)
    readme = (ROOT / "README.md").read_text()
    assert replace_block(readme, block, STUDY_BLOCK) == readme, "run `jaxcable figures`"
    head = headline_markdown(summary)
    assert replace_block(readme, head, HEADLINE_BLOCK) == readme, "run `jaxcable figures`"
    # The paper case inside a batch is the batch of one (batch = single to 1e-9).
    assert "metrics agree: flags and counts exactly, values to 1e-9 relative" in block
