"""Task functions and their Jacobians (thesis §2.2.2, (2.14)-(2.26)).

Dense matrices here serve the design-time analysis and the tests; the engines
use the closed forms in :mod:`etswarm.maths.controller`, which never build them.
"""

from __future__ import annotations

import numpy as np


def difference_matrix(n_robots: int) -> np.ndarray:
    """The ``(N-1, N)`` matrix D with ``(D x)_k = x_{k+1} - x_k``; ``J2 = D ⊗ I_n`` (2.17)."""
    d = np.zeros((n_robots - 1, n_robots))
    for k in range(n_robots - 1):
        d[k, k] = -1.0
        d[k, k + 1] = 1.0
    return d


def j1(n_robots: int, dims: int) -> np.ndarray:
    """Centroid Jacobian ``J1 = (1/N)(1_N^T ⊗ I_n)``, shape ``(n, Nn)`` (2.15)."""
    return np.kron(np.ones((1, n_robots)) / n_robots, np.eye(dims))


def j1_pinv(n_robots: int, dims: int) -> np.ndarray:
    """``J1† = 1_N ⊗ I_n``, shape ``(Nn, n)`` (2.18)."""
    return np.kron(np.ones((n_robots, 1)), np.eye(dims))


def j2(n_robots: int, dims: int) -> np.ndarray:
    """Formation Jacobian ``J2``, shape ``((N-1)n, Nn)`` (2.17)."""
    return np.kron(difference_matrix(n_robots), np.eye(dims))


def d_pinv(n_robots: int) -> np.ndarray:
    """``D†`` written out as (2.20)-(2.22), shape ``(N, N-1)``.

    Row i (1-based) is ``[1/N, ..., (i-1)/N, -(N-i)/N, ..., -1/N]``.
    """
    n = n_robots
    out = np.zeros((n, n - 1))
    for i in range(1, n + 1):
        for k in range(1, n):
            out[i - 1, k - 1] = k / n if k < i else -(n - k) / n
    return out


def j2_pinv(n_robots: int, dims: int) -> np.ndarray:
    """``J2† = D† ⊗ I_n``, shape ``(Nn, (N-1)n)``; block row j is ``J2,j†`` (2.19)-(2.22)."""
    return np.kron(d_pinv(n_robots), np.eye(dims))


def centroid(x: np.ndarray) -> np.ndarray:
    """``σ1 = J1 x`` for positions ``x`` of shape ``(..., N, n)`` -> ``(..., n)`` (2.14)."""
    return np.asarray(x).mean(axis=-2)


def formation(x: np.ndarray) -> np.ndarray:
    """``σ2 = J2 x`` for positions ``(..., N, n)`` -> ``(..., N-1, n)`` (2.16)."""
    x = np.asarray(x)
    return x[..., 1:, :] - x[..., :-1, :]
