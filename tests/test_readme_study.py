"""The README's failure-study block and the intro's headline: the headline's numbers are the
block's (one source), and the block holds what a reviewer reads (intervals, the paired
difference, the phase decomposition, the line alone). Recomputing the block from a fresh
10,000-state study takes ~5 minutes, too long for the suite: `benchmarks/readme_study.py` does
it (and fails if the README differs); `jaxcable figures` writes it."""

import re
from pathlib import Path

from jaxcable.report.figures import HEADLINE_BLOCK, STUDY_BLOCK

ROOT = Path(__file__).resolve().parent.parent


def _between(text, markers):
    begin, end = markers
    return text.split(begin, 1)[1].split(end, 1)[0]


def test_headline_is_the_blocks_numbers():
    readme = (ROOT / "README.md").read_text()
    block, head = _between(readme, STUDY_BLOCK), _between(readme, HEADLINE_BLOCK)
    share = r"(\d+\.\d) % \[(\d+\.\d), (\d+\.\d)\]"
    act = re.search(r"\| `actuator` \| " + share, block).groups()
    prev = re.search(r"\| `no_actuator` \| " + share, block).groups()
    paired = re.search(
        r"\| `no_actuator` \| ([+-]\d+\.\d) points \[([+-]\d+\.\d), ([+-]\d+\.\d)\]", block
    ).groups()
    want = (
        f"at scale, {act[0]} % [{act[1]}, {act[2]}] clean recoveries with actuator dynamics "
        f"against {prev[0]} % [{prev[1]}, {prev[2]}] without, a paired difference of "
        f"{paired[0]} points [{paired[1]}, {paired[2]}]"
    )
    assert want in head, (want, head)


def test_block_holds_intervals_the_phase_decomposition_and_the_line_alone():
    block = _between((ROOT / "README.md").read_text(), STUDY_BLOCK)
    assert "10,000 failure states" in block and "95 % Wilson intervals" in block
    assert "(Newcombe)" in block and "the first violation is in the connecting path" in block
    assert "| connecting path |" in block and "| line |" in block
    assert "The straight line alone" in block and "Paired, `actuator` minus `no_actuator`" in block
    assert "metrics agree: flags and counts exactly, values to 1e-9 relative" in block
