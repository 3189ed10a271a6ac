"""Zenoh key expressions of one run (docs/guide/launch.md). Robots are numbered 1..N on the wire.

``<run>`` namespaces every key, so two runs on one machine never see each
other's messages.
"""

from __future__ import annotations

import re
import secrets

from etswarm.errors import RunIdError

PREFIX = "etswarm"
_RUN_ID = re.compile(r"^[A-Za-z0-9_-]{1,64}$")


def new_run_id() -> str:
    return "run-" + secrets.token_hex(4)


def check_run_id(run: str) -> str:
    if not isinstance(run, str) or not _RUN_ID.fullmatch(run):
        raise RunIdError(f"run id {run!r}: use 1-64 letters, digits, '-' or '_'")
    return run


def state(run: str, robot: int) -> str:
    """Plant -> agent ``robot`` only: its own position and the tick."""
    return f"{PREFIX}/{run}/plant/{robot}/state"


def estimate(run: str, robot: int) -> str:
    """Agent ``robot`` -> its out-neighbours: its broadcast estimate."""
    return f"{PREFIX}/{run}/agent/{robot}/estimate"


def input_(run: str, robot: int) -> str:
    """Agent ``robot`` -> plant: its input and trigger report."""
    return f"{PREFIX}/{run}/agent/{robot}/input"


def control(run: str) -> str:
    """Plant -> everyone: stop/abort."""
    return f"{PREFIX}/{run}/control"


def alive(run: str, who: str | int) -> str:
    """Liveliness token of the plant (``"plant"``) or of agent ``who``."""
    return f"{PREFIX}/{run}/alive/{who}"


def all_alive(run: str) -> str:
    return f"{PREFIX}/{run}/alive/*"


def starting(run: str, robot: int) -> str:
    """Liveliness token of agent ``robot`` while it starts (loads, or compiles, its kernels): it is on its way."""
    return f"{PREFIX}/{run}/starting/{robot}"


def all_starting(run: str) -> str:
    return f"{PREFIX}/{run}/starting/*"


def session(run: str, who: str | int, zid: str) -> str:
    """Liveliness token of the Zenoh session ``zid`` of the plant (``"plant"``) or of agent ``who``: one per
    process, so two sessions holding one identity show (:mod:`sim_server.identities`)."""
    return f"{PREFIX}/{run}/session/{who}/{zid}"


def sessions_of(run: str, who: str | int) -> str:
    return f"{PREFIX}/{run}/session/{who}/*"


def all_sessions(run: str) -> str:
    return f"{PREFIX}/{run}/session/**"


def mirror(run: str, key: str) -> str:
    """The observers' copy of run key ``key`` (``etswarm/<run>/...``): ``etswarm/<run>/mirror/...``."""
    prefix = f"{PREFIX}/{run}/"
    if not key.startswith(prefix):
        raise ValueError(f"{key!r} is not a key of run {run!r}")
    return f"{prefix}mirror/{key[len(prefix):]}"


def all_mirror(run: str) -> str:
    """Every key of the observers' mirror of a run."""
    return f"{PREFIX}/{run}/mirror/**"
