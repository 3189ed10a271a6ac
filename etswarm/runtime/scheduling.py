"""What the OS offers a realtime run: a realtime priority for the plant's clock and for the transport's threads,
a low one for the recording's, the interpreter's thread switch interval; each call says what it got.

Linux only does what the process may do (root, or ``CAP_SYS_NICE``, or an
``RLIMIT_RTPRIO``); anywhere else the calls fall back and say so. No I/O.
"""

from __future__ import annotations

import os
import sys

CLOCK_FIFO_PRIORITY = 10  # SCHED_FIFO priority of the plant's clock thread (1..99; low: the kernel's own stay above)
TRANSPORT_FIFO_PRIORITY = 5  # the Zenoh threads that carry (and run the callbacks of) a run's messages
TRANSPORT_THREADS = ("rx-", "tx-", "net-", "acc-", "app-", "tokio-rt-worker")  # Zenoh's thread names
BACKGROUND_NICE = 10  # the recording's threads yield to the run's own
_allowed: list = []  # the CPUs the pinned thread could use before it was pinned
SWITCH_INTERVAL_S = 0.0002  # how long a thread may hold the GIL while another waits (CPython's default is 5 ms)


def realtime_clock_thread(priority: int = CLOCK_FIFO_PRIORITY) -> str:
    """Put the calling thread (the plant's clock) in ``SCHED_FIFO`` at ``priority``; returns what it got, in
    words. Threads started later by this one inherit it (the clock starts none; the run folder is written
    after :func:`ordinary_thread`)."""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))  # 0: the calling thread (Linux)
        return f"SCHED_FIFO priority {priority}"
    except (AttributeError, OSError, PermissionError) as exc:
        why = getattr(exc, "strerror", None) or type(exc).__name__
        return f"no realtime priority ({why})"


def pin_thread() -> str:
    """Keep the calling thread (the plant's clock) on one CPU, the first it may use: it wakes where its
    caches are (measured: fewer late inputs on two cores). What it got, in words."""
    try:
        cpus = sorted(os.sched_getaffinity(0))
        if len(cpus) < 2:
            return "one CPU only: not pinned"
        _allowed[:] = cpus  # (ordinary_thread gives them back)
        os.sched_setaffinity(0, {cpus[0]})  # 0: the calling thread (Linux)
        return f"pinned to CPU {cpus[0]}"
    except (AttributeError, OSError) as exc:
        return f"not pinned ({getattr(exc, 'strerror', None) or type(exc).__name__})"


def _threads():
    """(tid, name) of this process's threads (Linux), else nothing."""
    out = []
    try:
        for t in os.listdir("/proc/self/task"):
            try:
                with open(f"/proc/self/task/{t}/comm") as fh:
                    out.append((int(t), fh.read().strip()))
            except OSError:
                pass  # (a thread that ended meanwhile)
    except OSError:
        pass
    return out


def realtime_transport(priority: int = TRANSPORT_FIFO_PRIORITY) -> str:
    """Put this process's Zenoh threads (:data:`TRANSPORT_THREADS`: they receive the messages and run their
    callbacks) in ``SCHED_FIFO`` at ``priority``; the recording's and other threads stay as they are. What
    it got, in words."""
    done, refused = 0, None
    for tid, name in _threads():
        if name.startswith(TRANSPORT_THREADS):
            try:
                os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(priority))
                done += 1
            except (AttributeError, OSError) as exc:
                refused = getattr(exc, "strerror", None) or type(exc).__name__
    if refused:
        return f"no realtime priority for the transport ({refused})"
    return f"SCHED_FIFO priority {priority} for {done} transport threads" if done else "no transport threads found"


def ordinary_thread(nice: int = 0) -> None:
    """The calling thread back at the normal policy, at ``nice``, on any CPU (after a realtime loop)."""
    if _allowed:
        try:
            os.sched_setaffinity(0, set(_allowed))
        except (AttributeError, OSError):
            pass
    try:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    except (AttributeError, OSError):
        pass
    try:
        os.setpriority(os.PRIO_PROCESS, 0, nice)
    except (AttributeError, OSError):
        pass


def background_thread() -> None:
    """The calling thread (a recording's sender) at the normal policy and a low priority, whatever it was
    started from."""
    ordinary_thread(BACKGROUND_NICE)


def quick_thread_switches(interval: float = SWITCH_INTERVAL_S) -> None:
    """A waiting thread gets the GIL within ``interval`` (a clock that wakes must not wait 5 ms for it)."""
    sys.setswitchinterval(interval)
