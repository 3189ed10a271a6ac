"""The run's randomness: measurement and actuator noise, random initial conditions, all from the run's seed.

Every draw comes from a generator of its own, ``numpy.random.default_rng([seed,
0, purpose, robot])`` with robots numbered 1..N (``robot`` 0 for draws of the
whole team), so a draw never depends on another purpose's or on process
scheduling, and both engines, the plant and every agent draw the same numbers
(the link model's generators, ``[seed, j, i]`` and ``[seed, j, i, 1]`` with
j ≥ 1, never collide with these):

==================  =======  ==========================================================
purpose             code     draws
==================  =======  ==========================================================
measurement         1        robot i's own measured position: ``x_i(k) + v_i(k)``, v ~ N(0, σ_p² I), k = 0..K
actuation           2        robot i's applied input: ``u_i(k) + w_i(k)``, w ~ N(0, σ_u² I), k = 0..K-1
initial positions   3        ``[robots] initial_positions = {random = ...}`` (robot 0: the team, N × n)
initial estimates   4        ``[robots] initial_estimates = {random = ...}`` (robot i: agent i's N × n)
graph               5        ``[graph] kind = "erdos_renyi"`` (robot 0; its seed is ``graph.seed`` if given)
formation           6        ``[tasks.formation_shape] shape = "random"`` (robot 0, N × n)
==================  =======  ==========================================================
"""

from __future__ import annotations

import numpy as np
from numba import njit

MEASUREMENT, ACTUATION, INITIAL_POSITIONS, INITIAL_ESTIMATES = 1, 2, 3, 4


def rng(seed: int, purpose: int, robot: int) -> np.random.Generator:
    """The generator of ``purpose`` for 1-based ``robot`` (0: the whole team)."""
    return np.random.default_rng([int(seed), 0, int(purpose), int(robot)])


def robot_series(seed: int, purpose: int, std: float, robot: int, n_steps: int, dims: int) -> np.ndarray:
    """``(K+1, n)`` Gaussian draws of standard deviation ``std`` for 1-based ``robot``, from its own generator."""
    return rng(seed, purpose, robot).normal(0.0, std, size=(n_steps + 1, dims))


def series(seed: int, purpose: int, std: float, n_robots: int, n_steps: int, dims: int) -> np.ndarray:
    """``(K+1, N, n)``: :func:`robot_series` of every robot."""
    out = np.empty((n_steps + 1, n_robots, dims))
    for i in range(n_robots):
        out[:, i, :] = robot_series(seed, purpose, std, i + 1, n_steps, dims)
    return out


def arrays(scn) -> tuple[bool, np.ndarray, np.ndarray]:
    """``(on, measurement, actuation)`` of a scenario: the noise the engines add, ``(K+1, N, n)`` each [m and
    m/s]; without noise ``on`` is False and the arrays are minimal zeros."""
    n, dims, k = scn.n_robots, scn.dims, scn.steps
    if not (scn.position_std or scn.input_std):
        return False, np.zeros((1, n, dims)), np.zeros((1, n, dims))
    meas = series(scn.seed, MEASUREMENT, scn.position_std, n, k, dims) if scn.position_std else np.zeros((k + 1, n, dims))
    act = series(scn.seed, ACTUATION, scn.input_std, n, k, dims) if scn.input_std else np.zeros((k + 1, n, dims))
    return True, meas, act


@njit(cache=True, error_model="numpy", inline="always")
def measure(x, meas_k, out):
    """Each robot's measured own position at a step: ``x + v`` [m], written to ``out`` (N, n)."""
    for i in range(x.shape[0]):
        for d in range(x.shape[1]):
            out[i, d] = x[i, d] + meas_k[i, d]


@njit(cache=True, error_model="numpy", inline="always")
def actuate(u, act_k, gone):
    """The inputs the robots apply: ``u + w`` [m/s], in place; a robot whose agent is ``gone`` does not move by
    its actuators (the crash policy decides its input alone)."""
    for i in range(u.shape[0]):
        if not gone[i]:
            for d in range(u.shape[1]):
                u[i, d] = u[i, d] + act_k[i, d]


def draw_initial(spec, seed: int, purpose: int, shape, robots: int) -> np.ndarray:
    """Random initial conditions ``spec`` (``{random = "uniform", low, high}`` or ``{random = "normal",
    mean, std}``, bounds scalars or per-dimension lists) of ``shape``, one generator per leading row when
    ``robots`` > 0 (agent i's estimate from its own), else one for the whole array."""
    def one(g, sub):
        if spec.random == "uniform":
            return g.uniform(np.asarray(spec.low, float), np.asarray(spec.high, float), size=sub)
        return g.normal(np.asarray(spec.mean, float), spec.std, size=sub)

    if robots:
        return np.stack([one(rng(seed, purpose, i + 1), shape[1:]) for i in range(shape[0])])
    return one(rng(seed, purpose, 0), shape)
