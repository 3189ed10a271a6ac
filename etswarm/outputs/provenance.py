"""How a result was made (``summary.json``'s ``provenance``): version, commit, command line, config, date, host."""

from __future__ import annotations

import datetime
import hashlib
import os
import platform
import shlex
import socket
import subprocess
import sys
from importlib import metadata
from pathlib import Path

PACKAGES = ("numpy", "numba", "scipy", "eclipse-zenoh", "rerun-sdk", "msgpack", "matplotlib", "pydantic",
            "cryptography")
ROOT = Path(__file__).resolve().parents[2]  # a checkout's root (its .git, if any)
ENV_COMMAND = "ETSWARM_COMMAND"  # the user's command line, handed by a launcher to the processes it starts


def _version(name: str) -> str | None:
    try:
        return metadata.version(name)
    except metadata.PackageNotFoundError:
        return None


def _git(root) -> dict | None:
    if not (root / ".git").exists():
        return None
    try:
        head = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True,
                              timeout=5).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, timeout=5).stdout.strip() != ""
    except (OSError, subprocess.SubprocessError):
        return None
    return {"commit": head or None, "dirty": dirty}


def _command() -> str:
    """This process's command line as typed (``etswarm ...``, not the console script's full path)."""
    head = Path(sys.argv[0]).name if sys.argv and sys.argv[0] else "python"
    return shlex.join(["etswarm" if head in ("etswarm", "cli.py") else head, *sys.argv[1:]])


def collect(config_text: str) -> dict:
    """The provenance of a run whose resolved config is ``config_text``."""
    git = _git(ROOT)
    return {
        "etswarm": _version("etswarm"),
        "git_commit": git["commit"] if git else None,
        "git_dirty": git["dirty"] if git else None,
        "command": os.environ.get(ENV_COMMAND) or _command(),
        "process": shlex.join([sys.executable, *sys.argv]),
        "config_sha256": hashlib.sha256(config_text.encode()).hexdigest(),
        "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "host": socket.gethostname(),
        "platform": platform.platform(),
        "python": platform.python_version(),
        "packages": {name: _version(name) for name in PACKAGES},
    }
