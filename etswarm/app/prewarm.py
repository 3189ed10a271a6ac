"""Compiling the observer step in a second process while a first run after an install compiles the rest.

On an empty kernel cache the first ``etswarm simulate`` spends most of its time
in numba, one core busy and the other idle. The observer step
(:func:`etswarm.maths.observer.advance`) is its largest shared kernel and the
last the step kernel's typing reaches, so a helper process started as soon as
the run is known compiles it into numba's cache (``python -m
etswarm.app.prewarm last|held``) while the run imports, sets up its trigger
and compiles the rest; the step kernel then loads it from the cache. Nothing
changes but the time: a helper that is late or fails leaves the run to compile
the step itself, as it always did. A warm cache starts no helper.
"""

from __future__ import annotations

import subprocess
import sys
import threading

import numpy as np

#: The observer step's two forms in the batch engine: each link's held value read from its sender's last
#: broadcast (a perfect network, ``src`` given), or from the link's own held value (a link model).
VARIANTS = ("last", "held")


def _advance_args(variant: str) -> tuple:
    """Arguments of the types :mod:`etswarm.engine.batch` passes :func:`~etswarm.maths.observer.advance` (tiny
    arrays: only their types matter)."""
    m, n, dims = 2, 2, 2
    xhat = np.zeros((m, n, dims))
    s1d = np.zeros((3, dims))
    ints = np.zeros(m + 1, dtype=np.int64)
    args = (xhat, np.arange(m, dtype=np.int64), np.zeros((m, dims)), np.zeros((m, n, dims)), ints, s1d[0], s1d[1],
            np.zeros((n, dims)), 1.0, 1.0, 1.0, 1.0, 1.0, 1e-3, np.zeros((m, dims)))
    return args + (np.zeros(m, dtype=np.int64),) if variant == "last" else args


def variant(scn) -> str | None:
    """The observer step a batch run of ``scn`` on its own compiles into its kernel (:data:`VARIANTS`), or None
    when it is not a cached kernel of its own (the threaded step of a big team)."""
    from etswarm.engine import batch

    if batch.threads_pay(scn):
        return None
    return "last" if batch.reads_last(scn) else "held"


def cached(name: str) -> bool:
    """Whether the observer step ``name`` (:data:`VARIANTS`) is compiled, here or in numba's cache. Only the
    cache's index is read (:func:`etswarm.engine.fastcall.in_cache`): a load would also set numba's code
    generator up, a second or so the run spends later anyway, and hold the helper back by as much."""
    from etswarm.engine import fastcall
    from etswarm.maths.observer import advance

    return fastcall.in_cache(advance, _advance_args(name))


def start(scn) -> subprocess.Popen | None:
    """Start the helper for a batch run of ``scn`` if its observer step is not compiled yet; None if not needed
    (or it could not start: then the run compiles it itself)."""
    name = variant(scn)
    if name is None or cached(name):
        return None
    from etswarm.app import procargs

    try:
        proc = subprocess.Popen([sys.executable, "-m", "etswarm.app.prewarm", name], env=procargs.child_env(),
                                stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    except OSError:
        return None
    # reaped when it ends, whether or not the run is still going: it never outlives its work by more than that
    threading.Thread(target=proc.wait, name="etswarm-prewarm", daemon=True).start()
    return proc


def compile_variant(name: str) -> None:
    """Compile the observer step ``name`` into numba's cache (what the helper process does)."""
    if name not in VARIANTS:
        raise ValueError(f"unknown observer step {name!r}; one of {', '.join(VARIANTS)}")
    from etswarm.maths.observer import advance

    advance(*_advance_args(name))


def main(argv=None) -> int:
    args = sys.argv[1:] if argv is None else argv
    try:
        for name in args:
            compile_variant(name)
    except KeyboardInterrupt:  # (a Ctrl-C meant for the run reaches its whole process group)
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
