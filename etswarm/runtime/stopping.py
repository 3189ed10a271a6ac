"""A stop request (Ctrl-C, SIGTERM) for the plant and agent processes that is neither lost nor noisy.

Python's default turns SIGINT into a ``KeyboardInterrupt`` raised wherever
the main thread happens to be. Raised inside llvmlite's ctypes callbacks while
numba loads a compiled kernel, it is printed as an "Exception ignored"
traceback and dropped, and the process goes on waiting for peers that were
told to stop. So the signals here only set a
flag, and the processes' waiting loops call :func:`check`, which raises
``KeyboardInterrupt`` (or ``SystemExit`` for an agent's SIGTERM) in the main
thread, at a point that handles it. Every wait of the main thread is a loop of
short waits that calls it. stdlib only, so it is cheap to import first.
"""

from __future__ import annotations

import atexit
import contextlib
import os
import signal
import sys
import threading
import time

STOPS = {signal.SIGINT, signal.SIGTERM}
requested = threading.Event()
parent_gone = threading.Event()  # the stop came from the parent's death (watch_parent)
_stop_with: list = []  # what check() raises: the first stop signal's exception
#: The pid of the process that started this one, set by the spawner (the launcher, or the plant for a fresh
#: agent): a child that finds another parent at its start knows it was orphaned while it started.
PARENT_ENV = "ETSWARM_PARENT_PID"
PARENT_CHECK_S = 0.25  # how often a run process looks whether its parent is still there [s]


def install(*, sigterm_exit: int | None = None) -> None:
    """SIGINT and SIGTERM request a stop; ``check`` then raises ``KeyboardInterrupt``, or for SIGTERM with
    ``sigterm_exit`` given, ``SystemExit(sigterm_exit)``."""

    def on_signal(signum, _frame):
        _request(SystemExit(sigterm_exit) if signum == signal.SIGTERM and sigterm_exit is not None
                 else KeyboardInterrupt())

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, STOPS)  # a stop that came while held (held_stops) arrives now


def _request(exc: BaseException) -> None:
    if not requested.is_set():
        _stop_with.append(exc)
        requested.set()


def watch_parent(*, sigterm_exit: int | None = None, on_orphan=None, hard_after: float | None = None,
                 name: str = "process") -> None:
    """Act once the process that started this one is gone (killed, even with SIGKILL, which it cannot pass
    on), within :data:`PARENT_CHECK_S`: ``on_orphan()`` (remove what must not outlive the run: its keys), then a
    stop as SIGTERM would request. A process still importing has nothing of its own yet and leaves at once;
    with ``hard_after`` [s] (an agent: nothing of its own to write) it leaves that long after the request
    even if its main thread has not come to a stop. The parent is :data:`PARENT_ENV`'s pid when the spawner
    set it, else the parent at this call."""
    given = os.environ.get(PARENT_ENV, "")
    parent = _parent[0] = int(given) if given.isdigit() else os.getppid()
    code = 130 if sigterm_exit is None else sigterm_exit

    def leave(why):
        print(f"{name}: the process that started it is gone; {why}", file=sys.stderr, flush=True)
        os._exit(code)

    def look():
        while not requested.is_set():
            if os.getppid() != parent:  # (the kernel gave this process a new parent: the old one is gone)
                parent_gone.set()
                try:
                    if on_orphan is not None:
                        on_orphan()
                finally:
                    if not _running.is_set():
                        leave("leaving (nothing had started)")
                    _request(SystemExit(sigterm_exit) if sigterm_exit is not None else KeyboardInterrupt())
                if hard_after is not None:
                    time.sleep(hard_after)
                    leave("leaving")
                return
            time.sleep(PARENT_CHECK_S)

    threading.Thread(target=look, name="parent-watch", daemon=True).start()


_running = threading.Event()  # run_main's main has started (its imports are done)
_parent: list = [None]  # the pid watch_parent watches


def orphaned() -> bool:
    """Whether the process that started this one is gone (now, not at the watcher's next look)."""
    return parent_gone.is_set() or (_parent[0] is not None and os.getppid() != _parent[0])


def child_env(env=None) -> dict:
    """The environment of a run process this one starts: this one named as its parent (:func:`watch_parent`)."""
    env = dict(os.environ if env is None else env)
    env[PARENT_ENV] = str(os.getpid())
    return env


@contextlib.contextmanager
def held_stops():
    """Start the processes of a run inside this: the stop signals are blocked in this thread meanwhile, so a child
    is born with them held (a blocked signal waits, it is not lost) and takes them once :func:`install` has put
    its handler in. Without it a stop in the child's first moments (the interpreter's own start-up) ends it
    with a traceback. Only for children that call :func:`install` (``python -m sim_server``, ``python -m agent``):
    another would keep them blocked."""
    old = signal.pthread_sigmask(signal.SIG_BLOCK, STOPS)
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


def check() -> None:
    """Raise the stop request's exception if a stop was requested (main thread, in its waiting loops)."""
    if requested.is_set():  # (set only after _stop_with got its exception)
        exc = _stop_with[0]
        raise type(exc)(*exc.args)


def wait(event: threading.Event, timeout: float, *, step: float = 0.1) -> bool:
    """``event.wait(timeout)`` in short waits that :func:`check` between them."""
    deadline = time.monotonic() + timeout
    while True:
        check()
        left = deadline - time.monotonic()
        if left <= 0:
            return event.is_set()
        if event.wait(min(step, left)):
            return True


def run_main(load_main, name: str, *, sigterm_exit: int | None = None, note: str = "", on_orphan=None,
             hard_after: float | None = None) -> None:
    """The ``python -m`` entry of a process: :func:`install` first (a stop during the imports is kept for
    later) and :func:`watch_parent` (``on_orphan``, ``hard_after``), then ``load_main()()`` and exit with its
    status. A stop that arrives before ``main`` handles it (while importing or loading) ends the process with
    one line and status 130.

    Before the imports, the maths libraries are held to one thread each (unless the environment says
    otherwise): a process is one robot's small matrices, several of them share a few cores, and a BLAS
    thread pool per process only spins. After ``main``, :func:`exit_now`."""
    single_threaded_maths()
    arm_fast_exit()
    install(sigterm_exit=sigterm_exit)
    watch_parent(sigterm_exit=sigterm_exit, on_orphan=on_orphan, hard_after=hard_after, name=name)
    try:
        main = load_main()
        _running.set()
        code = main()
    except KeyboardInterrupt:
        print(f"{name}: interrupted while starting{note}", file=sys.stderr, flush=True)
        os._exit(130)  # now: a half-done import must not turn the exit into a re-raised SIGINT
    exit_now(code)


MATHS_THREADS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


def single_threaded_maths(env=None) -> None:
    """One thread per maths library (BLAS, OpenMP) unless the environment sets one: this process's (before
    numpy's import), or ``env``, a child's."""
    env = os.environ if env is None else env
    for var in MATHS_THREADS:
        env.setdefault(var, "1")


_exit_code: list = [None]  # the status the last exit handler leaves with (set by exit_now; None: a normal exit)
_armed = threading.Event()


def interrupts_survive_callbacks() -> None:
    """Keep a Ctrl-C that lands inside a ctypes callback (llvmlite's, while numba compiles or caches a kernel
    on a fresh install): Python would print it as an ignored exception, traceback and all, and lose it. It is
    raised again in the main thread instead, a moment later from another thread (raised now, it would land in
    this hook, still inside the callback), and taken there once Python runs outside a callback: one line."""
    import _thread

    previous = sys.unraisablehook

    def hook(unraisable):
        if isinstance(unraisable.exc_value, KeyboardInterrupt):
            later = threading.Timer(0.01, _thread.interrupt_main)
            later.daemon = True
            later.start()
            return
        previous(unraisable)

    sys.unraisablehook = hook


def arm_fast_exit() -> None:
    """Register the exit handler that ends the process without the interpreter's teardown. It must be the
    first handler registered (handlers run last-registered first), so call this before the imports whose
    handlers should still run (rerun's closes its sinks)."""
    if not _armed.is_set():
        _armed.set()
        atexit.register(_leave)


def _leave() -> None:
    if _exit_code[0] is None:  # not exit_now's exit (argparse's, say): the interpreter ends it as usual
        return
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):
            pass
    os._exit(_exit_code[0])


def exit_now(code) -> None:
    """End the process with status ``code`` once its work is out, without the interpreter's teardown.

    Everything a normal exit does for the files still happens: the other (non-daemon) threads are waited
    for, the ``atexit`` handlers registered after :func:`arm_fast_exit` run (rerun's closes its sinks),
    stdout and stderr are flushed. What is skipped is unloading the modules, numba's compiled code above
    all, while the rest of the run may still need the cores."""
    code = 0 if code is None else code
    if not isinstance(code, int):  # (sys.exit's convention: a message means status 1)
        print(code, file=sys.stderr)
        code = 1
    _exit_code[0] = code
    arm_fast_exit()
    sys.exit(code)
