r"""Where the test suite's time goes: per test file, its wall time and the time JAX spent
tracing, lowering and compiling (or loading from the compilation cache) in it, and the largest
compilations with the test that paid for them.

    .venv/bin/python benchmarks/suite_compiles.py                     # the README's command
    .venv/bin/python benchmarks/suite_compiles.py --top 60 --json s.json
    .venv/bin/python benchmarks/suite_compiles.py -- tests/test_recovery.py -q -n 2

It runs pytest (by default the README's test command, with ``--durations=0``) with a
``sitecustomize`` module first on ``PYTHONPATH`` that sends JAX's compile log
(``JAX_LOG_COMPILES=1``: "Finished tracing / jaxpr to MLIR module conversion / XLA
compilation of ... in ... sec", "Persistent compilation cache hit for ...") of every Python
process (the xdist workers, the CLI subprocesses, the notebook kernels, the Dask workers) to
one file per process, tagged with ``PYTEST_CURRENT_TEST`` (inherited by the subprocesses).
Nothing of it reaches the tests' output: JAX's own stderr handler is not installed
(``JAX_LOGGING_LEVEL=NOTSET``). The module imports only ``logging``, so a process interrupted
at start-up (``tests/test_interrupts.py``) is interrupted where it would be without it.

Times overlap where programs nest (a jit traced inside another's trace is counted in both),
and an "XLA compilation" includes a load from the persistent cache (marked ``hit``).
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
README_ARGS = ["-q", "-n", "2", "--dist", "loadfile"]

_HOOK = r"""
import logging, os, time

_DIR = os.environ.get("JAXCABLE_COMPILE_LOG_DIR")


class _CompileLog(logging.Handler):
    def emit(self, record):
        msg = record.getMessage()
        if not msg.startswith(("Finished", "Persistent compilation cache hit")):
            return
        msg = msg.split(" with key")[0].replace("\n", " ")
        test = os.environ.get("PYTEST_CURRENT_TEST", "-").split(" (")[0]
        with open(os.path.join(_DIR, f"{os.getpid()}.log"), "a") as f:
            f.write(f"{time.time():.3f}\t{test}\t{msg}\n")


if _DIR:
    _logger = logging.getLogger("jax")
    _logger.addHandler(_CompileLog())
    _logger.propagate = False
"""

_EVENT = re.compile(
    r"Finished (XLA compilation of|tracing|jaxpr to MLIR module conversion) (\S+)"
    r"(?: for jit)? in ([0-9.]+) sec"
)
_DURATION = re.compile(r"\s*([0-9.]+)s (setup|call|teardown)\s+(\S+?)::")


def read_logs(folder: Path):
    """Every compile-log event of the processes' logs in ``folder``: ``(test, kind, name,
    seconds, hit)``, ``hit`` where the compilation was a load from the persistent cache."""
    events = []
    for path in sorted(folder.glob("*.log")):
        hit = False
        for line in path.read_text().splitlines():
            _, test, msg = line.split("\t", 2)
            if msg.startswith("Persistent compilation cache hit"):
                hit = True
                continue
            m = _EVENT.match(msg)
            if not m:
                continue
            kind = {"XLA compilation of": "compile", "tracing": "trace"}.get(m.group(1), "lower")
            events.append((test, kind, m.group(2), float(m.group(3)), hit and kind == "compile"))
            if kind == "compile":
                hit = False
    return events


def summarize(events, durations: dict, top: int) -> dict:
    per_file = collections.defaultdict(collections.Counter)
    for test, kind, _, sec, _ in events:
        per_file[test.split("::")[0]][kind] += sec
    files = sorted(set(per_file) | set(durations), key=lambda f: -durations.get(f, 0.0))
    rows = [
        {
            "file": f,
            "test_s": round(durations.get(f, 0.0), 1),
            **{k: round(per_file[f][k], 1) for k in ("compile", "trace", "lower")},
        }
        for f in files
    ]
    big = sorted((e for e in events if e[1] == "compile"), key=lambda e: -e[3])[:top]
    totals = collections.Counter()
    for _, kind, _, sec, hit in events:
        totals[kind + ("_hit" if hit else "")] += sec
    return {
        "test_s": round(sum(durations.values()), 1),
        "totals_s": {k: round(v, 1) for k, v in sorted(totals.items())},
        "files": rows,
        "largest_compilations": [
            {"seconds": round(sec, 1), "program": name, "cache": "hit" if hit else "new", "test": t}
            for t, _, name, sec, hit in big
        ],
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--top", type=int, default=40, help="the largest compilations listed")
    parser.add_argument("--json", help="also write the summary as JSON to this path")
    parser.add_argument("pytest_args", nargs="*", help="after --: pytest's arguments")
    args = parser.parse_args()
    pytest_args = args.pytest_args or README_ARGS
    with tempfile.TemporaryDirectory(prefix="jaxcable-suite-compiles-") as tmp:
        hook, logs = Path(tmp, "hook"), Path(tmp, "logs")
        hook.mkdir()
        logs.mkdir()
        (hook / "sitecustomize.py").write_text(_HOOK)
        env = dict(os.environ)
        env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(hook), env.get("PYTHONPATH")]))
        env.update(
            JAXCABLE_COMPILE_LOG_DIR=str(logs), JAX_LOG_COMPILES="1", JAX_LOGGING_LEVEL="NOTSET"
        )
        cmd = [sys.executable, "-m", "pytest", *pytest_args, "--durations=0"]
        print("running:", " ".join(cmd), flush=True)
        t = time.perf_counter()
        proc = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True)
        wall = time.perf_counter() - t
        durations = collections.Counter()
        for line in proc.stdout.splitlines():
            m = _DURATION.match(line)
            if m:
                durations[m.group(3)] += float(m.group(1))
        summary = summarize(read_logs(logs), durations, args.top)
    summary["wall_s"] = round(wall, 1)
    summary["pytest"] = proc.stdout.strip().splitlines()[-1] if proc.stdout.strip() else ""
    summary["returncode"] = proc.returncode
    print(f"\n{summary['pytest']} (wall {wall:.0f} s; rc {proc.returncode})")
    print(f"test time {summary['test_s']:.0f} s; JAX: {summary['totals_s']}\n")
    print("| test file | test s | compile s | trace s | lower s |\n|---|---|---|---|---|")
    for r in summary["files"]:
        print(f"| {r['file']} | {r['test_s']} | {r['compile']} | {r['trace']} | {r['lower']} |")
    print("\n| s | program | cache | test |\n|---|---|---|---|")
    for c in summary["largest_compilations"]:
        print(f"| {c['seconds']} | `{c['program']}` | {c['cache']} | {c['test']} |")
    if args.json:
        Path(args.json).write_text(json.dumps(summary, indent=1))
    sys.exit(proc.returncode)


if __name__ == "__main__":
    main()
