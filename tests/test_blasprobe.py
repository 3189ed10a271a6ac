"""etswarm.blasprobe: numba's import-time BLAS probe no longer imports scipy.linalg, and BLAS still works."""

import subprocess
import sys
import textwrap

import pytest


def _run(code: str) -> str:
    out = subprocess.run([sys.executable, "-c", textwrap.dedent(code)], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    return out.stdout.strip()


_FIRST_KERNEL = """
    import sys
    import numpy as np
    from numba import njit
    njit(lambda a: a.sum())(np.ones(3))   # numba loads its registries (numba.np.arraymath) here
    print("scipy.linalg" in sys.modules)
"""


def test_numba_alone_imports_scipy_linalg_at_its_first_kernel():
    # the control: without etswarm numba's probe imports scipy.linalg, so the next test can tell
    assert _run(_FIRST_KERNEL) == "True"


def test_with_etswarm_the_first_kernel_does_not_import_scipy_linalg_and_blas_still_works():
    out = _run("import etswarm\n" + textwrap.dedent(_FIRST_KERNEL) + textwrap.dedent("""
        import numba.np.arraymath as am
        print(am._HAVE_BLAS)                                   # what numba's own probe finds with scipy
        a = np.arange(6.0).reshape(2, 3)
        b = np.arange(3.0)
        print(np.array_equal(njit(lambda a, b: np.dot(a, b))(a, b), a @ b), "scipy.linalg" in sys.modules)
        x, y = np.arange(5.0), np.array([1.0, -2.0, 0.5])
        print(np.allclose(njit(lambda x, y: np.correlate(x, y))(x, y), np.correlate(x, y)))
    """))
    assert out.split() == ["False", "True", "True", "True", "True"]


def test_a_simulate_run_leaves_scipy_linalg_unimported():
    out = _run("""
        import sys
        import etswarm
        run = etswarm.simulate(etswarm.load("thesis", duration=0.05))
        print(run.x.shape[0] > 1, "scipy.linalg" in sys.modules)
    """)
    assert out.split() == ["True", "False"]


def test_scipy_linalg_imported_first_is_left_alone():
    out = _run("""
        import sys
        import scipy.linalg
        import etswarm
        import numpy as np
        from numba import njit
        print(njit(lambda a, b: np.dot(a, b))(np.eye(2), np.ones(2)).tolist())
        import numba.np.arraymath as am
        print(am._HAVE_BLAS)
    """)
    assert out.splitlines() == ["[1.0, 1.0]", "True"]


@pytest.mark.parametrize("name", ["scipy.linalg", "scipy.linalg.cython_blas"])
def test_only_the_probe_is_blocked(name):
    # once numba's registries are loaded, scipy.linalg imports normally in the same process
    out = _run(f"""
        import etswarm, importlib, sys
        import numba.np.arraymath
        m = importlib.import_module({name!r})
        print(m.__name__, any(type(f).__module__ == "etswarm.blasprobe" for f in sys.meta_path))
    """)
    assert out == f"{name} False"
