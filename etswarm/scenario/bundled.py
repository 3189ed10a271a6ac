"""The example scenarios shipped with etswarm (package data): their names, their files, copies to edit.

``etswarm simulate thesis`` names one; ``etswarm examples`` lists them and copies them out. A name is a
file's stem in the package's ``config`` folder (the checkout's ``config/`` is that folder).
"""

from __future__ import annotations

import difflib
import re
import shutil
import tomllib
from pathlib import Path

from etswarm.errors import ScenarioError

DIR = Path(__file__).resolve().parents[1] / "config"
SESSION = DIR / "zenoh-session.json5"  # the Zenoh session file every process of a run starts from


def names() -> list[str]:
    """The bundled scenarios' names, sorted."""
    return sorted(p.stem for p in DIR.glob("*.toml"))


def path(name: str) -> Path:
    """The file of the bundled scenario ``name`` (``thesis`` or ``thesis.toml``); ScenarioError if there is none
    (with the closest names)."""
    stem = name[:-5] if name.endswith(".toml") else name
    if re.fullmatch(r"[A-Za-z0-9._-]+", stem) and (DIR / f"{stem}.toml").is_file():
        return DIR / f"{stem}.toml"
    raise ScenarioError(f"no bundled scenario named {name!r} ({_hint(stem)})")


def _hint(stem: str) -> str:
    close = difflib.get_close_matches(stem, names(), n=3)
    return f"did you mean {' or '.join(close)}?" if close else f"the bundled ones: {', '.join(names())}"


def resolve(source: str | Path) -> Path:
    """A scenario file to read for ``source``: the file if there is one, else the bundled scenario of that name.
    ScenarioError (one line) if it is neither."""
    p = Path(source)
    if p.is_file():
        return p
    if p.exists():
        raise ScenarioError(f"config {p}: not a file")
    if p.parent == Path(".") and p.suffix in ("", ".toml"):  # a bare name: a bundled scenario's?
        stem = p.stem
        if re.fullmatch(r"[A-Za-z0-9._-]+", stem) and (DIR / f"{stem}.toml").is_file():
            return DIR / f"{stem}.toml"
        raise ScenarioError(f"config file not found: {p} (nor a bundled scenario: {_hint(stem)})")
    raise ScenarioError(f"config file not found: {p}")


def describe(name: str) -> str:
    """The first line of the bundled scenario's leading comment (what it is)."""
    for line in path(name).read_text().splitlines():
        if line.startswith("#"):
            return line.lstrip("# ").strip()
        if line.strip():
            break
    return ""


def includes(file: Path) -> list[Path]:
    """The files ``file`` includes, directly or not (relative to each file, as the loader reads them)."""
    out, todo = [], [file]
    while todo:
        f = todo.pop()
        try:
            inc = tomllib.loads(f.read_text()).get("include")
        except (OSError, tomllib.TOMLDecodeError):
            continue
        if isinstance(inc, str):
            nxt = (f.parent / inc).resolve()
            if nxt not in out and nxt.is_file():
                out.append(nxt)
                todo.append(nxt)
    return out


def copy_out(chosen: list[str], dest: str | Path) -> list[Path]:
    """Copy the bundled scenarios ``chosen`` (and the files they include) into the folder ``dest``; an existing
    file is never overwritten (ScenarioError). Returns the files written."""
    dest = Path(dest)
    if dest.exists() and not dest.is_dir():
        raise ScenarioError(f"--to {dest}: a file, not a folder")
    files: list[Path] = []
    for name in chosen:
        f = path(name)
        for g in [f, *includes(f)]:
            if g not in files:
                files.append(g)
    taken = [dest / f.name for f in files if (dest / f.name).exists()]
    if taken:
        raise ScenarioError(f"{taken[0]} exists: give another folder with --to, or remove it")
    dest.mkdir(parents=True, exist_ok=True)
    for f in files:
        shutil.copyfile(f, dest / f.name)
    return [dest / f.name for f in files]
