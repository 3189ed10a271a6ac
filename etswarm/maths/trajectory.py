"""Desired task trajectories (thesis §2.2.3).

Each path kind is a pure function of the sample times returning the desired
value and its time derivative, so both engines precompute the same arrays.
"""

from __future__ import annotations

import numpy as np


def cubic(t_s: np.ndarray, start: np.ndarray, goal: np.ndarray, duration_s: float):
    """Cubic point-to-point path with zero end velocities (2.27).

    ``σ1d(t) = p0 + (pf - p0)(3τ² - 2τ³)``, ``τ = min(t/tf, 1)``; it holds at
    ``pf`` after ``tf``.

    Parameters
    ----------
    t_s : (K,) times [s].
    start, goal : (n,) end points [m].
    duration_s : tf [s], > 0.

    Returns
    -------
    pos : (K, n) desired centroid [m]; vel : (K, n) its derivative [m/s].
    """
    t = np.asarray(t_s, dtype=float)
    p0 = np.asarray(start, dtype=float)
    pf = np.asarray(goal, dtype=float)
    tau = np.minimum(t / duration_s, 1.0)
    shape = 3.0 * tau**2 - 2.0 * tau**3
    dshape = np.where(t < duration_s, (6.0 * tau - 6.0 * tau**2) / duration_s, 0.0)
    pos = p0 + (pf - p0) * shape[:, None]
    vel = (pf - p0) * dshape[:, None]
    return pos, vel


PATHS = {"cubic": cubic}
