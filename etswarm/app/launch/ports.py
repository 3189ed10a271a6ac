"""The loopback ports of a launch: a block per run, held by a lock file so that concurrent launches never share one."""

from __future__ import annotations

import os
import socket
import sys
from pathlib import Path

from etswarm.errors import EtswarmError

PORT_LIMIT = 32768  # stay below the ephemeral range
PORT_STEP = 100
LOCK_DIR = Path(os.environ.get("XDG_RUNTIME_DIR") or "/tmp") / "etswarm-ports"


def port_free(port: int, host: str = "127.0.0.1") -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((host, port))
        except OSError:
            return False
    return True


class PortBlock:
    """A block of loopback ports held for one run: a lock file per block (``flock``) keeps concurrent
    launches of this machine off each other's blocks; the ports themselves are bound by the run's
    processes (a program that takes one meanwhile makes the launch move to another block)."""

    def __init__(self, base: int, count: int, fd: int | None):
        self.base, self.count, self.fd = base, count, fd

    @staticmethod
    def take(base: int, count: int, *, explicit: bool = False, skip=()) -> "PortBlock":
        """The first block at ``base`` or above (steps of :data:`PORT_STEP`) that no other launch holds and
        whose ports are free now; with ``explicit`` only ``base`` itself."""
        if not 1024 <= base <= 65535 - count:
            raise EtswarmError(f"port {base}: a run of {count - 1} agents needs ports {base}..{base + count - 1}, "
                               "between 1024 and 65535")
        candidates = [base] if explicit else range(base, PORT_LIMIT - count, PORT_STEP)
        for b in candidates:
            if b in skip:
                continue
            fd = _lock(b)
            if fd is None and not explicit:
                continue  # another launch holds it
            if all(port_free(b + i) for i in range(count)):
                if b != base:
                    print(f"etswarm: port {base} is taken (another run?); using ports {b}..{b + count - 1}",
                          file=sys.stderr)
                return PortBlock(b, count, fd)
            if fd is not None:
                os.close(fd)
        if explicit:
            taken = next(i for i in range(count) if not port_free(base + i))
            raise EtswarmError(f"port {base + taken} ({port_role(taken, count)}) is taken on 127.0.0.1")
        raise EtswarmError(f"no free block of {count} loopback ports found above {base}")

    def release(self) -> None:
        if self.fd is not None:
            os.close(self.fd)
            self.fd = None


def port_role(offset: int, count: int) -> str:
    """Whose port ``base + offset`` is in a block of ``count`` (:func:`ports_needed`)."""
    if offset == 0:
        return "the plant's"
    return "the observers'" if offset == count - 1 else f"agent {offset}'s"


def _lock(base: int) -> int | None:
    """An exclusive lock on the block at ``base`` (its file descriptor), or None if another process holds it."""
    import fcntl

    try:
        LOCK_DIR.mkdir(parents=True, exist_ok=True)
        fd = os.open(LOCK_DIR / f"{base}.lock", os.O_RDWR | os.O_CREAT, 0o600)
    except OSError:
        return None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        os.close(fd)
        return None
    return fd


def pick_ports(base: int, count: int, *, explicit: bool = False) -> int:
    """A base port such that ``base .. base+count-1`` are free on loopback now (no lock held: the shell
    script's plan)."""
    block = PortBlock.take(base, count, explicit=explicit)
    block.release()
    return block.base


def ports_needed(n_robots: int) -> int:
    """The ports of a run: the plant's, one per agent, and the observers' endpoint."""
    return n_robots + 2
