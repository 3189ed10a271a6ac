"""Numba functions handed to the kernels as function pointers of one signature: the triggers and the robot models.

A kernel that takes such a pointer is compiled once for every function of
that signature (its code does not depend on which one it calls), and a
function once for every kernel. :class:`FunctionPointer` compiles a numba
dispatcher for its class's signature and refuses one whose return type is
another (a pointer of another type would corrupt the call).
"""

from __future__ import annotations

import warnings

from numba import types

from etswarm.errors import PluginError

# the kernels take triggers and robot models as function pointers (numba's first-class functions): they work,
# and numba's note that the feature is experimental would only alarm a user at each compile
warnings.filterwarnings("ignore", message=".*First-class function type feature is experimental")


def _plain(t):
    """``t`` without literal types, inside a tuple too (``Tuple(Literal[bool](True), float64)``)."""
    if isinstance(t, types.BaseTuple):
        return tuple(types.unliteral(x) for x in t)
    return types.unliteral(t)


class FunctionPointer(types.WrapperAddressProtocol):
    """A numba dispatcher compiled for :attr:`SIGNATURE`; subclasses set it, and :attr:`RETURNS`, the return
    type in words for the error a wrong one gets."""

    SIGNATURE = None
    RETURNS = ""

    def __init__(self, dispatcher, name: str = ""):
        sig = self.SIGNATURE
        self.dispatcher, self.name = dispatcher, name or getattr(dispatcher, "__name__", "function")
        dispatcher.compile(sig.args)
        cres = dispatcher.get_compile_result(sig)
        rt = cres.signature.return_type
        if _plain(rt) != _plain(sig.return_type):
            raise PluginError(f"returns {rt}; it should return {self.RETURNS}")
        self.address = cres.library.get_pointer_to_function(cres.fndesc.llvm_cfunc_wrapper_name)

    def __wrapper_address__(self):
        return self.address

    def signature(self):
        return self.SIGNATURE

    def __call__(self, *args):
        return self.dispatcher(*args)
