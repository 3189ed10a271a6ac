"""Compiled kernels called many times without numba's per-call dispatch, and what numba's cache holds of them.

numba's dispatcher types every argument of every call to pick the compiled
version. For a kernel that takes a function pointer (a trigger, a robot
model) that typing runs in Python and costs about ten times the kernel of a
small team: an agent's tick spent 300 µs there and 30 µs computing.
:func:`resolve` types the arguments once and returns the compiled version's
own entry point, which still converts each argument (so it reads the arrays
given each call) but no longer chooses.
"""

from __future__ import annotations


def resolve(dispatcher, args: tuple):
    """The compiled version of ``dispatcher`` for the types of ``args`` (compiled, or loaded from numba's cache,
    now if need be), as a plain callable. Call it only with arguments of those same types: the arrays, tuples
    and function pointers given here (updated in place) and scalars of the same kind; it does not check."""
    sig = tuple(dispatcher.typeof_pyval(a) for a in args)
    cres = dispatcher.overloads.get(sig)
    if cres is None:
        dispatcher.compile(sig)
        cres = dispatcher.overloads[sig]
    return cres.entry_point


def in_cache(dispatcher, args: tuple) -> bool:
    """Whether the version of ``dispatcher`` for the types of ``args`` is compiled in this process or listed in
    numba's on-disk cache index (current for the source). Nothing is compiled or loaded: only the index is
    read, with numba's own reader, which is not public, so anything unexpected (another numba, the JIT
    disabled) answers True, "nothing to do"."""
    try:
        index = dispatcher._cache._cache_file._load_index()  # {} when absent or stale (the source changed)
        # the signature numba compiles for these arguments (an omitted default is a type of its own)
        sig = tuple(dispatcher.fold_argument_types(tuple(map(dispatcher.typeof_pyval, args)), {})[1])
        return sig in dispatcher.overloads or any(key[0] == sig for key in index)
    except Exception:  # noqa: BLE001 - a question for speed only: whatever goes wrong, say it is there
        return True
