"""The package's layers: imports run one way only (model -> limits -> maps | recovery -> ... ->
io -> report -> cli), siblings do not import each other, and there is no cycle. Read from the
source (every ``import``, also those inside functions), so a backward arrow fails here before
it fails anywhere else."""

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parent.parent / "jaxcable"

#: Layer of each part of the package (longest prefix wins). A module may import modules of
#: lower layers and of its own subpackage; never a higher layer or a sibling of its layer.
LAYERS = {
    "jaxcable._version": 0,
    "jaxcable.errors": 0,
    "jaxcable.xla": 0.5,  # compile options of the rollout programs (jax.jit's compiler_options)
    "jaxcable.parallel": 0.5,
    "jaxcable.chunks": 0.5,
    "jaxcable.batching": 0.5,
    "jaxcable.stats": 0.5,  # intervals of shares (pure NumPy; report.stats re-exports it)
    "jaxcable.model": 1,
    "jaxcable.limits": 2,
    "jaxcable.maps": 3,
    "jaxcable.recovery": 3,
    "jaxcable.studies": 4,
    "jaxcable.design": 5,
    "jaxcable.io": 6,
    "jaxcable.runs": 6.5,  # the run layer: chunks here, on Dask workers, in job-array shards
    "jaxcable.examples": 6,  # the shipped files (data; read at the edge)
    "jaxcable.report": 7,
    "jaxcable.cli": 8,
    # Side module: the NumPy/HiGHS references (tests and benchmarks only); nothing in the
    # package may import it.
    "jaxcable.reference": 9,
    "jaxcable": 10,  # the public namespace (__init__)
}
SIDE = {"jaxcable.reference"}


def _modules() -> dict[str, Path]:
    out = {}
    for path in PACKAGE.rglob("*.py"):
        rel = path.relative_to(PACKAGE.parent).with_suffix("")
        parts = list(rel.parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


MODULES = _modules()


def _part(name: str) -> str:
    """The LAYERS key of a module (longest prefix)."""
    best = max((k for k in LAYERS if name == k or name.startswith(k + ".")), key=len)
    return best


def _imports(name: str, path: Path) -> set[str]:
    """jaxcable modules imported by ``name`` (anywhere in the file)."""
    tree = ast.parse(path.read_text())
    is_pkg = path.name == "__init__.py"
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names if a.name.split(".")[0] == "jaxcable"}
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:  # relative import
                pkg = name.split(".") if is_pkg else name.split(".")[:-1]
                pkg = pkg[: len(pkg) - node.level + 1]
                base = ".".join(pkg + ([base] if base else []))
            if base.split(".")[0] != "jaxcable":
                continue
            for alias in node.names:
                sub = f"{base}.{alias.name}"
                out.add(sub if sub in MODULES else base)
    out.discard(name)
    return out


GRAPH = {name: _imports(name, path) for name, path in MODULES.items()}


def test_the_layer_table_covers_every_module():
    for name in MODULES:
        assert _part(name) in LAYERS, name
    # A new subpackage must be placed in the table deliberately.
    tops = {".".join(n.split(".")[:2]) for n in MODULES if n != "jaxcable"}
    assert tops <= set(LAYERS), sorted(tops - set(LAYERS))


@pytest.mark.parametrize("name", sorted(MODULES))
def test_imports_run_one_way(name):
    part = _part(name)
    for target in sorted(GRAPH[name]):
        tpart = _part(target)
        if tpart == part:
            continue  # within one subpackage (cycles are checked below)
        assert tpart not in SIDE, f"{name} imports the side module {target}"
        assert LAYERS[tpart] < LAYERS[part], (
            f"{name} (layer {LAYERS[part]}, {part}) imports {target} (layer {LAYERS[tpart]}, "
            f"{tpart}): imports must run model -> limits -> maps | recovery -> io -> report -> cli"
        )


def test_no_import_cycles():
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(node):
        state[node] = 1
        stack.append(node)
        for nxt in sorted(GRAPH.get(node, ())):
            if nxt not in GRAPH:
                continue
            if state.get(nxt) == 1:
                cycle = stack[stack.index(nxt) :] + [nxt]
                raise AssertionError("import cycle: " + " -> ".join(cycle))
            if nxt not in state:
                visit(nxt)
        stack.pop()
        state[node] = 2

    for node in sorted(GRAPH):
        if node not in state:
            visit(node)


def test_library_reads_no_environment_and_no_files_below_io():
    """STYLE: the library never reads files or environment variables; files are parsed at the
    edge (io, cli)."""
    for name, path in MODULES.items():
        if LAYERS[_part(name)] >= LAYERS["jaxcable.io"]:
            continue
        text = path.read_text()
        for banned in ("os.environ", "getenv(", "open(", "read_text(", "tomllib"):
            assert banned not in text, f"{name} uses {banned}"


def _top_imports(path: Path) -> set[str]:
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.add(node.module.split(".")[0])
    return out


def test_only_the_run_layer_starts_processes():
    """Issue 16: nothing below jaxcable.runs starts processes or talks to a cluster (the CLI
    above it only passes flags)."""
    banned = {"dask", "distributed", "subprocess", "multiprocessing", "concurrent"}
    for name, path in MODULES.items():
        if name.startswith("jaxcable.runs") or name == "jaxcable.cli":
            continue
        used = _top_imports(path) & banned
        assert not used, f"{name} imports {sorted(used)}"


def test_the_checker_catches_a_backward_import(tmp_path):
    """The checker itself: a model module that imports the recovery is refused."""
    fake = tmp_path / "m.py"
    fake.write_text("from jaxcable.recovery.rollout import simulate\n")
    targets = _imports("jaxcable.model.fake", fake)
    assert targets == {"jaxcable.recovery.rollout"}
    assert LAYERS[_part("jaxcable.recovery.rollout")] > LAYERS[_part("jaxcable.model.fake")]


@pytest.mark.parametrize("old", ["config", "sweep", "store", "plots", "kinematics"])
def test_the_0_1_re_export_modules_are_gone(old):
    """The 0.1 flat modules (deprecated re-exports in 0.2) were removed in 0.3."""
    assert not (PACKAGE / f"{old}.py").exists()
    assert f"jaxcable.{old}" not in MODULES


def test_jc_kinematics_is_the_model_module_without_a_warning():
    """``jc.kinematics`` (the README's library section) stays: the module
    ``jaxcable.model.kinematics``, not a deprecated re-export."""
    import warnings

    import jaxcable as jc
    import jaxcable.model.kinematics as mk

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert jc.kinematics is mk
        from jaxcable import kinematics

        assert kinematics is mk
