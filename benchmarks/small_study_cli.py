r"""The small failure study through the command line, end to end, this tree beside a baseline
commit (default 8043bf6, 0.2) in one run:

    .venv/bin/python benchmarks/small_study_cli.py              # 1 cold + 3 warm runs per tree
    .venv/bin/python benchmarks/small_study_cli.py --rounds 5 --baseline none

Each run is a fresh process, as a user's: ``jaxcable study <tree's failure_study_small.toml>
--out DIR --no-progress`` through the tree's console entry (``jaxcable.cli:run``, or ``main``
in trees without it) (48 states x 3 planning variants = 144 rollouts, the CLI's devices:
one per core), wall time from the process's start to its exit. Each tree has its own
compilation cache folder (``JAXCABLE_CACHE_DIR``), empty before its cold run; the warm runs
alternate between the trees round after round, so a change in the machine's load moves both
alike. The baseline is extracted with ``git archive`` and imported as ``jaxcable_base``
(``rollout_rate._baseline_package``); its CLI runs from there with its own study file.
This tree also reports the traced programs kept in ``<cache>/jaxcable-programs``
(``jaxcable.runs.programs``).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(Path(__file__).resolve().parent))

from rollout_rate import _baseline_package  # noqa: E402


def _run(tree: dict, out: Path) -> float:
    env = dict(os.environ, JAXCABLE_CACHE_DIR=str(tree["cache"]))
    env.pop("XLA_FLAGS", None)
    if tree["path"]:
        env["PYTHONPATH"] = os.pathsep.join([tree["path"], env.get("PYTHONPATH", "")])
    # The tree's console entry, as the `jaxcable` executable calls it: `run` where the tree has
    # one (it ends the process itself), else `main` (0.2's entry).
    code = (
        f"import sys; import {tree['package']}.cli as c; f = getattr(c, 'run', None); "
        "sys.exit(c.main(sys.argv[1:])) if f is None else f()"
    )
    cmd = [sys.executable, "-c", code, "study", tree["study"], "--out", str(out), "--no-progress"]
    t = time.perf_counter()
    proc = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t
    if proc.returncode != 0:
        raise SystemExit(f"{tree['name']}: exit {proc.returncode}\n{proc.stderr[-2000:]}")
    return wall


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=3, help="warm runs per tree")
    parser.add_argument("--baseline", default="8043bf6", help="the commit to compare ('none')")
    parser.add_argument("--json", default=None, help="also write the results here")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="jaxcable-small-study-") as tmp:
        tmp = Path(tmp)
        trees = [
            dict(
                name="this tree",
                package="jaxcable",
                path="",
                study=str(ROOT / "sweeps" / "failure_study_small.toml"),
                cache=tmp / "cache-now",
            )
        ]
        if args.baseline != "none":
            pkg = _baseline_package(args.baseline, tmp / "base")
            trees.append(
                dict(
                    name=f"baseline {args.baseline}",
                    package=pkg,
                    path=str(tmp / "base"),
                    study=str(tmp / "base" / pkg / "examples" / "failure_study_small.toml"),
                    cache=tmp / "cache-base",
                )
            )
        for tree in trees:
            tree["cold"] = _run(tree, tmp / f"{tree['package']}-cold.zarr")
            tree["warm"] = []
            print(f"{tree['name']}: cold {tree['cold']:.1f} s", flush=True)
        for k in range(args.rounds):
            for tree in trees if k % 2 == 0 else trees[::-1]:
                tree["warm"].append(_run(tree, tmp / f"{tree['package']}-warm{k}.zarr"))
                print(f"{tree['name']}: warm {tree['warm'][-1]:.1f} s", flush=True)
        programs = trees[0]["cache"] / "jaxcable-programs"
        kept = sorted(p.stat().st_size for p in programs.glob("*.bin")) if programs.is_dir() else []
        print(f"\nmachine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores")
        print(f"programs kept by this tree: {len(kept)} ({sum(kept) / 1e6:.2f} MB)\n")
        print("| tree | cold s | warm s (min) | warm s (median) | warm runs |")
        print("|---|---|---|---|---|")
        for tree in trees:
            w = tree["warm"]
            print(
                f"| {tree['name']} | {tree['cold']:.1f} | {min(w):.1f} | "
                f"{statistics.median(w):.1f} | {len(w)} |"
            )
        if args.json:
            rows = [{k: v for k, v in t.items() if k in ("name", "cold", "warm")} for t in trees]
            Path(args.json).write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
