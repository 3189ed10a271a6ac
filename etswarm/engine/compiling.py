"""Compiling a user's plug-in (a trigger, a robot model) for the signature its kernels call, with one line naming it when it cannot be."""

from __future__ import annotations

from etswarm.errors import PluginError
from etswarm.scenario import plugins


def compile_plugin(what: str, name: str, fn, pointer, takes: str):
    """``fn`` (a numba dispatcher, or a plain function, compiled here) as a ``pointer``
    (:class:`etswarm.maths.pointers.FunctionPointer` subclass); PluginError naming ``what`` ``name`` if it
    does not compile for ``takes`` or returns another type."""
    from numba import njit
    from numba.core.errors import NumbaError

    if not hasattr(fn, "get_compile_result"):  # plain Python: compile it
        fn = njit(error_model="numpy")(fn)
    try:
        return pointer(fn, name)
    except PluginError as exc:
        raise PluginError(f"{what} {name!r} {exc}") from None
    except NumbaError as exc:
        raise plugins.compile_error(what, name, exc, takes, pointer.RETURNS) from None
    except Exception as exc:
        raise PluginError(f"{what} {name!r} does not compile: {type(exc).__name__}: {exc}") from None
