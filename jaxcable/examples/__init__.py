r"""The example files shipped with jaxcable: sweeps, failure cases, failure studies, tuning and
sensitivity files, and robots (``robots/``). In the repository this folder is also
``sweeps/`` (a link). List and copy them with :func:`names` and :func:`copy`, or
``jaxcable example NAME``."""

from __future__ import annotations

import shutil
from importlib import resources
from pathlib import Path

__all__ = ["folder", "names", "path", "copy"]


def folder() -> Path:
    """The folder holding the example files (inside the installed package)."""
    return Path(str(resources.files(__name__)))


def names() -> list[str]:
    """The example files' names (without ``.toml``)."""
    return sorted(p.stem for p in folder().glob("*.toml"))


def path(name: str) -> Path:
    """The path of example ``name`` (with or without ``.toml``); KeyError if there is none."""
    stem = name[:-5] if name.endswith(".toml") else name
    p = folder() / f"{stem}.toml"
    if not p.is_file():
        raise KeyError(stem)
    return p


def copy(dest: str | Path, name: str | None = None) -> list[Path]:
    r"""Copy example ``name`` (default: all of them) and the robot files they use into the
    folder ``dest``; files already there are never overwritten (FileExistsError). Returns the
    paths written."""
    dest = Path(dest)
    sources = [path(name)] if name else [folder() / f"{n}.toml" for n in names()]
    robots = sorted((folder() / "robots").glob("*.toml"))
    targets = [(s, dest / s.name) for s in sources] + [
        (r, dest / "robots" / r.name) for r in robots
    ]
    clash = [str(t) for _, t in targets if t.exists() and t.read_bytes() != _.read_bytes()]
    if clash:
        raise FileExistsError(f"{clash[0]} exists (and differs); refusing to overwrite it")
    written = []
    for src, target in targets:
        if target.exists():
            continue
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(src, target)
        written.append(target)
    return written
