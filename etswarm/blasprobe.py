"""Defers numba's import-time BLAS probe, which imports scipy.linalg, to the first kernel that uses BLAS.

When numba loads its array registries (on a process's first compile or cache load) its ``numba.np.arraymath``
imports ``scipy.linalg.cython_blas`` only to set one flag, ``_HAVE_BLAS``, that picks how a jitted
``np.correlate``/``np.convolve`` forms inner products. scipy.linalg is a quarter of a warm run's imports
and etswarm's kernels use no BLAS. :func:`install` (called by ``import etswarm``) makes that one probe
fail, then sets the flag to what numba's probe finds with scipy installed (a declared dependency of etswarm),
so a jitted ``np.dot`` still imports BLAS when it is compiled, exactly as before: only the import moves.
Every other import of scipy.linalg, before or after, is untouched.
"""

from __future__ import annotations

import importlib.abc
import importlib.util
import sys

PROBED = "numba.np.arraymath"
BLOCKED = ("scipy.linalg", "scipy.linalg.cython_blas")


class _BlockBlas(importlib.abc.MetaPathFinder):
    """Fails the import of scipy.linalg while the probing module runs (a module already imported is not
    looked up again, so a process that imported scipy.linalg before keeps it)."""

    def find_spec(self, name, path, target=None):
        if name in BLOCKED:
            raise ImportError(f"{name}: deferred by etswarm.blasprobe until a kernel needs BLAS")
        return None


class _ProbeLoader(importlib.abc.Loader):
    """Runs ``numba.np.arraymath`` with scipy.linalg blocked, then sets its flag as numba's own probe would."""

    def __init__(self, loader):
        self.loader = loader

    def create_module(self, spec):
        return self.loader.create_module(spec)

    def exec_module(self, module):
        blocker = _BlockBlas()
        sys.meta_path.insert(0, blocker)
        try:
            self.loader.exec_module(module)
        finally:
            sys.meta_path.remove(blocker)
        if hasattr(module, "_HAVE_BLAS"):
            # numba's probe succeeds whenever scipy is importable; its ensure_blas() checks it again at compile
            module._HAVE_BLAS = importlib.util.find_spec("scipy") is not None


class _Finder(importlib.abc.MetaPathFinder):
    """Wraps the loader of ``numba.np.arraymath`` once, then steps aside."""

    def find_spec(self, name, path, target=None):
        if name != PROBED:
            return None
        sys.meta_path.remove(self)
        spec = importlib.util.find_spec(name)
        if spec is None or spec.loader is None:
            return spec
        spec.loader = _ProbeLoader(spec.loader)
        return spec


def install() -> None:
    """Put the deferring finder first on ``sys.meta_path``; nothing when numba's registries are loaded already,
    scipy.linalg is imported already, or it is installed already."""
    if PROBED in sys.modules or BLOCKED[0] in sys.modules:
        return
    if any(isinstance(f, _Finder) for f in sys.meta_path):
        return
    sys.meta_path.insert(0, _Finder())
