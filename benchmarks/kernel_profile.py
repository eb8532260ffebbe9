r"""Where a steady batch rollout's CPU time goes, by XLA kernel and by rollout stage (Linux,
``perf``):

    .venv/bin/python benchmarks/kernel_profile.py                  # 1,024 states, 10 s sampled
    .venv/bin/python benchmarks/kernel_profile.py --states 2048 --seconds 20 --top 40

``jax.profiler`` names XLA:CPU's kernels but undercounts them (1.35 s of a 3.87 s batch in
its trace, against 65 % of ``perf``'s samples in generated code), and ``perf`` sees the
generated code as anonymous memory. This script joins the two: a child process compiles the
public ``simulate_batch`` (the paper case's strategy, seeded failure states of cable 3, one
CPU device, the package's compile options, no compilation cache) with XLA's dump on
(``--xla_dump_to``: the object file of every kernel and the optimized HLO), runs it once,
then runs it again while ``perf record`` samples it; then it copies its executable anonymous
memory. Each kernel's code is found in that copy (a window of its object file's code without
relocations, matched once), so every sample in generated code gets its kernel, and the
kernel its rollout stage (the named scope in its HLO metadata: ``sense``, ``plan_events``,
``command``, ``plant_substeps``, ``update_metrics``, ...; see ``rollout._step``).

Printed: the share of all samples by where they fell (generated kernels, XLA's runtime, the
C library, ...), by stage, and the top kernels with their stage and HLO op name; ``--json``
also writes them. Shares are of the sampled CPU time of the whole process (both cores: with
one device the other core mostly waits in Eigen's pool, counted under the runtime).
"""

from __future__ import annotations

import argparse
import bisect
import collections
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def stages() -> tuple[str, ...]:
    """The rollout's stages: the named scopes of ``rollout._step``, in order."""
    import inspect

    from jaxcable.recovery import rollout

    return tuple(re.findall(r'named_scope\("(\w+)"\)', inspect.getsource(rollout._step)))


_CHILD = r"""
import os, sys, time
import jax
jax.config.update("jax_enable_x64", True)
import numpy as np
sys.path.insert(0, {bench!r})
import jaxcable
from rollout_rate import CASE, failure_cases, failure_states
cf = jaxcable.load_case(str(CASE))
r, v = failure_states(np.random.default_rng(0), {states})
cases = failure_cases(jaxcable, cf, r, v)
run = lambda: jax.block_until_ready(jaxcable.simulate_batch(cf.robot, cases, cf.settings))
run()
t = time.perf_counter(); run(); once = time.perf_counter() - t
open({ready!r}, "w").write(f"{{os.getpid()}} {{once}}")
t = time.perf_counter()
while time.perf_counter() - t < {seconds} + 2:
    run()
with open("/proc/self/maps") as maps, open("/proc/self/mem", "rb") as mem:
    for line in maps:
        p = line.split()
        if "x" in p[1] and (len(p) < 6 or p[5].startswith("[anon")):
            lo, hi = (int(x, 16) for x in p[0].split("-"))
            try:
                mem.seek(lo)
                data = mem.read(hi - lo)
            except OSError:
                continue
            open(os.path.join({memdir!r}, f"{{lo:x}}.bin"), "wb").write(data)
"""


def _run(cmd) -> str:
    return subprocess.run(cmd, capture_output=True, text=True, check=True).stdout


def _text_sections(obj: Path) -> dict[str, tuple[int, int]]:
    """``name -> (file offset, size)`` of the object file's code sections."""
    out = {}
    for line in _run(["readelf", "-SW", str(obj)]).splitlines():
        m = re.match(
            r"\s*\[\s*\d+\]\s+(\S+)\s+PROGBITS\s+[0-9a-f]+\s+([0-9a-f]+)\s+([0-9a-f]+)", line
        )
        if m and m.group(1) in (".text", ".ltext") and int(m.group(3), 16) > 0:
            out[m.group(1)] = (int(m.group(2), 16), int(m.group(3), 16))
    return out


def _relocated(obj: Path) -> dict[str, set[int]]:
    """The byte offsets of each section that the loader rewrites (relocations)."""
    out, cur = collections.defaultdict(set), None
    for line in _run(["readelf", "-rW", str(obj)]).splitlines():
        m = re.match(r"Relocation section '\.rela(\S+)'", line)
        if m:
            cur = m.group(1)
            continue
        m = re.match(r"^([0-9a-f]{8,})\s", line)
        if m and cur:
            off = int(m.group(1), 16)
            out[cur].update(range(off - 1, off + 8))
    return out


def _symbols(obj: Path) -> list[tuple[int, int, str]]:
    """The object file's functions: ``(offset, size, name)``."""
    out = []
    for line in _run(["nm", "-S", "--defined-only", str(obj)]).splitlines():
        p = line.split()
        if len(p) == 4 and p[2] in "tT":
            out.append((int(p[0], 16), int(p[1], 16), p[3]))
    return out


def kernel_map(dump: Path, memdir: Path, module: str) -> tuple[list, int]:
    """``([(start, end, kernel)], unmatched objects)``: where each kernel of ``module``'s
    object files lies in the copied memory."""
    mem = {int(p.stem, 16): p.read_bytes() for p in memdir.glob("*.bin")}
    spans, missed = [], 0
    for obj in sorted(dump.glob(f"{module}.*.o")):
        data = obj.read_bytes()
        relocs = _relocated(obj)
        start = None
        for sec, (off, size) in _text_sections(obj).items():
            code, bad, width = data[off : off + size], relocs.get(sec, set()), min(48, size)
            for at in range(0, max(1, size - width + 1), 8):
                if bad.intersection(range(at, at + width)):
                    continue
                pat = re.escape(code[at : at + width])
                hits = [(b, m.start()) for b, buf in mem.items() for m in re.finditer(pat, buf)]
                if len(hits) == 1:
                    start = hits[0][0] + hits[0][1] - at
                    break
            if start is not None:
                # (A function's offset is within its section: XLA's objects have one code
                # section, the one matched here.)
                syms = _symbols(obj) or [(0, size, obj.stem)]
                spans += [(start + o, start + o + max(n, 1), name) for o, n, name in syms]
                break
        missed += start is None
    return sorted(spans), missed


def _scopes(hlo: str) -> dict[str, str]:
    """``instruction name -> op_name`` metadata of the optimized HLO."""
    out = {}
    for m in re.finditer(r"^\s*(?:ROOT )?%?([\w.\-]+) = [^\n]*?op_name=\"([^\"]*)\"", hlo, re.M):
        out[m.group(1)] = m.group(2)
    return out


def _kernel_name(sym: str) -> str:
    return re.sub(r"_(elemental_)?kernel_module$", "", sym.replace("__compute_module_", ""))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--states", type=int, default=1024)
    parser.add_argument("--seconds", type=float, default=10.0, help="sampled steady time")
    parser.add_argument("--top", type=int, default=25)
    parser.add_argument("--json", type=Path, help="also write the tables here")
    parser.add_argument("--keep", type=Path, help="copy XLA's dump (HLO, object files) here")
    args = parser.parse_args()
    for tool in ("perf", "readelf", "nm"):
        if shutil.which(tool) is None:
            sys.exit(f"kernel_profile: needs `{tool}` on PATH (Linux perf and binutils)")
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        dump, memdir, ready = tmp / "dump", tmp / "mem", tmp / "ready"
        memdir.mkdir()
        code = _CHILD.format(
            bench=str(ROOT / "benchmarks"),
            states=args.states,
            ready=str(ready),
            seconds=args.seconds,
            memdir=str(memdir),
        )
        env = dict(os.environ, XLA_FLAGS=f"--xla_dump_to={dump}", JAX_COMPILATION_CACHE_DIR="")
        env.pop("JAXCABLE_CACHE_DIR", None)
        child = subprocess.Popen([sys.executable, "-c", code], env=env, cwd=ROOT)
        while not ready.exists():
            if child.poll() is not None:
                sys.exit(f"kernel_profile: the rollout process failed ({child.returncode})")
            time.sleep(0.5)
        pid, once = ready.read_text().split()
        data = tmp / "perf.data"
        subprocess.run(
            ["perf", "record", "-q", "-F", "1999", "-p", pid, "-o", str(data), "--"]
            + ["sleep", str(args.seconds)],
            check=True,
            capture_output=True,
        )
        if child.wait() != 0:
            sys.exit(f"kernel_profile: the rollout process failed ({child.returncode})")
        samples = _run(["perf", "script", "-i", str(data), "-F", "ip,dso"]).splitlines()
        hlo_file = max(dump.glob("*jit_rollout*cpu_after_optimizations.txt"), key=os.path.getsize)
        module = hlo_file.name.split(".")[0]
        spans, missed = kernel_map(dump, memdir, module)
        scopes = _scopes(hlo_file.read_text())
        if args.keep:
            shutil.copytree(dump, args.keep, dirs_exist_ok=True)
    names = stages()
    starts = [s[0] for s in spans]
    where, kernels = collections.Counter(), collections.Counter()
    for line in samples:
        p = line.split(maxsplit=1)
        if not p:
            continue
        ip = int(p[0], 16)
        i = bisect.bisect_right(starts, ip) - 1
        if i >= 0 and ip < spans[i][1]:
            where["XLA's generated kernels"] += 1
            kernels[_kernel_name(spans[i][2])] += 1
        else:
            dso = p[1].strip().strip("()").split("/")[-1] if len(p) > 1 else "?"
            where[re.sub(r"^perf-\d+\.map$", "generated code, not matched", dso)] += 1
    total = sum(where.values())

    def stage_of(kernel: str) -> str:
        return next((s for s in scopes.get(kernel, "").split("/") if s in names), "other")

    by_stage = collections.Counter()
    for k, n in kernels.items():
        by_stage[stage_of(k)] += n
    top = [
        (k, n, stage_of(k), scopes.get(k, "?").split("/")[-1])
        for k, n in kernels.most_common(args.top)
    ]
    print(
        f"{args.states} states, one batch {float(once):.2f} s; {total} samples "
        f"({len(spans)} kernels located, {missed} object files not matched)"
    )
    print("\nwhere the samples fell:")
    for k, n in where.most_common(8):
        print(f"  {100 * n / total:5.1f} %  {k}")
    print("\nby rollout stage (generated kernels):")
    for k, n in by_stage.most_common():
        print(f"  {100 * n / total:5.1f} %  {k}")
    print("\ntop kernels:")
    for k, n, stage, op in top:
        print(f"  {100 * n / total:5.1f} %  {k:36s} {stage:16s} {op}")
    if args.json:
        args.json.write_text(
            json.dumps(
                {
                    "states": args.states,
                    "batch_s": float(once),
                    "samples": total,
                    "where": {k: n / total for k, n in where.items()},
                    "stages": {k: n / total for k, n in by_stage.items()},
                    "top": [
                        {"kernel": k, "share": n / total, "stage": s, "op": o} for k, n, s, o in top
                    ],
                },
                indent=1,
            )
        )


if __name__ == "__main__":
    main()
