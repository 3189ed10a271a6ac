"""Robot models the plant integrates (docs/guide/robots.md): one interface for the built-in ones and a user's.

The thesis's robots are single integrators, ``ẋ_i = u_i`` (§2.1): the
observer, the controller and the triggers all assume it. A robot that is not
a point keeps that scheme on a **controlled point** ``y_i`` (what the plant
reports as the robot's position, what the agents estimate and steer) and
integrates its own state ``z_i`` (S,) underneath:

| model              | state z                    | the scheme's u_i drives                                       |
|--------------------|----------------------------|---------------------------------------------------------------|
| single_integrator  | y (n)                      | ``ẏ = u`` (the thesis's, unchanged)                            |
| unicycle (n = 2)   | axle (p_x, p_y), heading θ | ``y = p + ℓ (cos θ, sin θ)``; ``(v, ω) = R(θ)ᵀ u`` scaled by (1, 1/ℓ), saturated at ``v_max``, ``omega_max`` |
| double_integrator  | y (n), velocity v (n)      | ``v̇ = a = k_v (u − v)``, ``‖a‖ ≤ a_max``, ``ẏ = v``                |

The unicycle is the standard near-identity (off-axle point) linearization:
with ``ℓ = offset_m > 0`` the map from ``(v, ω)`` to ``ẏ`` is invertible, so
``ẏ = u`` exactly as long as neither ``v`` nor ``ω`` saturates. Over a step
``dt`` the plant holds ``(v, ω)`` and integrates the unicycle exactly (arcs),
so the point's velocity turns with θ within the step: the point tracks
``y + dt u`` to ``O(dt² |ω| |u|)`` per step. The double integrator tracks
``u`` with the time constant ``1/k_v`` (exact integration of a held ``a``).

**The interface.** A model's step is a numba function of :data:`SIGNATURE`::

    saturated = step(z, u, dt, params, y)

that advances the robot's state ``z`` (S,) in place over ``dt`` [s] under
the scheme's input ``u`` (n,) [m/s], writes the controlled point ``y`` (n,)
[m], and returns whether it saturated (bool). Its first n state entries are
a position in the world that moves with the point (an agent that drifted
from the plant shifts them; docs/guide/robots.md). A model also says how
long its state is and how a robot starts from its point and heading
(:class:`Model`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numba import njit, types

from etswarm.maths import pointers

#: The type of every robot model's step: ``(z, u, dt, params, y) -> saturated``.
SIGNATURE = types.boolean(types.float64[::1], types.float64[::1], types.float64, types.float64[::1],
                          types.float64[::1])


@njit(cache=True, error_model="numpy")
def single_integrator(z, u, dt, params, y):
    """``ẏ = u`` (the thesis's robots): ``y⁺ = y + dt u``."""
    for d in range(y.shape[0]):
        z[d] += dt * u[d]
        y[d] = z[d]
    return False


@njit(cache=True, error_model="numpy")
def unicycle(z, u, dt, params, y):
    """A differential-drive robot driven at the point ``offset_m`` ahead of its axle; params (offset_m, v_max,
    omega_max). ``v = cos θ u_x + sin θ u_y``, ``ω = (−sin θ u_x + cos θ u_y)/ℓ``, each clipped, then the
    arc of ``(v, ω)`` held over dt."""
    ell, v_max, w_max = params[0], params[1], params[2]
    th = z[2]
    c, s = math.cos(th), math.sin(th)
    v = c * u[0] + s * u[1]
    w = (-s * u[0] + c * u[1]) / ell
    sat = False
    if v > v_max:
        v, sat = v_max, True
    elif v < -v_max:
        v, sat = -v_max, True
    if w > w_max:
        w, sat = w_max, True
    elif w < -w_max:
        w, sat = -w_max, True
    th1 = th + w * dt
    if abs(w * dt) < 1e-9:  # (a straight line: the arc's limit, without dividing by ω)
        z[0] += v * dt * math.cos(th + 0.5 * w * dt)
        z[1] += v * dt * math.sin(th + 0.5 * w * dt)
    else:
        z[0] += v / w * (math.sin(th1) - s)
        z[1] -= v / w * (math.cos(th1) - c)
    z[2] = th1
    y[0] = z[0] + ell * math.cos(th1)
    y[1] = z[1] + ell * math.sin(th1)
    return sat


@njit(cache=True, error_model="numpy")
def double_integrator(z, u, dt, params, y):
    """Velocity tracked by an acceleration loop; params (k_v, a_max): ``a = k_v (u − v)`` scaled to
    ``‖a‖ ≤ a_max``, held over dt: ``y⁺ = y + dt v + dt²/2 a``, ``v⁺ = v + dt a``."""
    n = y.shape[0]
    kv, a_max = params[0], params[1]
    a2 = 0.0
    for d in range(n):
        a = kv * (u[d] - z[n + d])
        a2 += a * a
    scale = 1.0
    sat = False
    if a2 > a_max * a_max:
        scale, sat = a_max / math.sqrt(a2), True
    for d in range(n):
        a = scale * kv * (u[d] - z[n + d])
        z[d] += dt * z[n + d] + 0.5 * dt * dt * a
        z[n + d] += dt * a
        y[d] = z[d]
    return sat


def _point_start(y0, heading, params):
    return np.array(y0, dtype=np.float64)


def _unicycle_start(y0, heading, params):
    ell = params[0]
    return np.array([y0[0] - ell * math.cos(heading), y0[1] - ell * math.sin(heading), heading])


def _double_start(y0, heading, params):
    return np.concatenate([np.asarray(y0, dtype=np.float64), np.zeros(len(y0))])


@dataclass(frozen=True)
class Model:
    """A robot model: its compiled ``step`` (:data:`SIGNATURE`), the names and defaults of its parameters
    (``params[0..P-1]`` in this order), the length of its state for ``n`` dimensions (``state(n)``), how a
    robot starts (``start(y0 (n,), heading [rad], params) -> z (S,)``), the dimensions it works in (None:
    any), and which state entry is its heading (None: it has none; drawn in the figures and the live view).
    Made with :func:`robot` for a user's model."""

    step: object
    params: dict = field(default_factory=dict)
    state: object = None  # int, or a function of n
    start: object = None
    dims: tuple | None = None
    heading: int | None = None
    name: str = ""

    def state_size(self, n: int) -> int:
        return int(self.state(n)) if callable(self.state) else int(self.state if self.state is not None else n)

    def pack(self, given: dict) -> np.ndarray:
        """The parameter vector: each name from ``given``, else its default."""
        return np.array([float(given[p] if p in given else d) for p, d in self.params.items()], dtype=np.float64)

    def initial(self, y0, heading: float, params: np.ndarray) -> np.ndarray:
        start = self.start or _point_start
        return np.ascontiguousarray(start(np.asarray(y0, dtype=np.float64), float(heading), params),
                                    dtype=np.float64)


BUILTIN = {
    "single_integrator": Model(single_integrator, {}, state=lambda n: n, start=_point_start,
                               name="single_integrator"),
    # (their parameters' defaults are the scenario's, etswarm.scenario.model.RobotsModel)
    "unicycle": Model(unicycle, dict.fromkeys(("offset_m", "v_max", "omega_max")), state=3, start=_unicycle_start,
                      dims=(2,), heading=2, name="unicycle"),
    "double_integrator": Model(double_integrator, dict.fromkeys(("k_v", "a_max")), state=lambda n: 2 * n,
                               start=_double_start, name="double_integrator"),
}


def robot(params: dict | None = None, state=None, start=None, dims=None, heading=None):
    """Decorate a step function as a robot :class:`Model`:
    ``@etswarm.robot(params={"tau": 0.1}, state=lambda n: 2 * n, start=my_start)``."""

    def wrap(fn) -> Model:
        return Model(step=fn, params=dict(params or {}), state=state, start=start,
                     dims=tuple(dims) if dims is not None else None, heading=heading,
                     name=getattr(fn, "__name__", "robot"))

    return wrap


class Compiled(pointers.FunctionPointer):
    """A robot model's step compiled for :data:`SIGNATURE`, handed to a kernel as a function pointer."""

    SIGNATURE = SIGNATURE
    RETURNS = "saturated: bool"


@njit(cache=True, error_model="numpy")
def advance(step, z, u, dt, params, y, saturated):
    """Every robot's step: ``z`` (M, S), ``u`` (M, n), ``y`` (M, n) written, ``saturated`` (M,) bool written."""
    for m in range(z.shape[0]):
        saturated[m] = step(z[m], u[m], dt, params, y[m])


@njit(cache=True, error_model="numpy")
def follow(z, y_model, x_own):
    """Shift each robot's world position (``z[:, :n]``) by ``x_own − y_model``: an agent's copy of its robot
    put back where the plant says its point is (a no-op, exactly, when they agree)."""
    for m in range(z.shape[0]):
        for d in range(x_own.shape[1]):
            z[m, d] += x_own[m, d] - y_model[m, d]
            y_model[m, d] = x_own[m, d]
