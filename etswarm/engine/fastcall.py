"""A compiled kernel called many times with arguments of the same types, without numba's per-call dispatch.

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
