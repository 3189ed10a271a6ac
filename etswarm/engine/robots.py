"""The robot model a scenario names, ready for a kernel and the plant: its compiled step, parameters and state.

One place for the batch engine, the plant (lockstep and realtime) and every
agent (which predicts its own robot's next point for its trigger), so all of
them step the same function with the same numbers. The thesis's single
integrator is None here: the kernels then keep their own ``x += dt u``,
unchanged. A plug-in model is compiled here and tried once, so one that does
not compile or returns the wrong type is one line naming it, before any run.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from etswarm.engine import compiling, fastcall
from etswarm.errors import PluginError
from etswarm.maths import robots as models
from etswarm.scenario import plugins


@dataclass
class Setup:
    """A run's robots: the model, its compiled step and parameters, every robot's state (N, S) and point."""

    name: str
    model: models.Model
    step: models.Compiled
    params: np.ndarray  # (P,)
    z: np.ndarray  # (N, S), stepped in place
    z0: np.ndarray  # (N, S) at step 0
    y: np.ndarray  # (N, n) scratch: the points a step writes
    saturated: np.ndarray  # (N,) bool, of the last step

    def kernel_args(self):
        """``(step, params, z, y, saturated)``: the kernels' robot argument."""
        return self.step, self.params, self.z, self.y, self.saturated

    @property
    def heading(self) -> int | None:
        return self.model.heading


def setup(scn) -> Setup | None:
    """The robots of ``scn``; None for the thesis's single integrators (the kernels' own step)."""
    r = scn.model.robots
    if r.model == "single_integrator":
        return None
    model = resolve(r.model, scn.trigger_dir)
    step = compiled(r.model, scn.trigger_dir)
    params = model.pack(r.model_params())
    z0 = initial_states(model, scn.x0, r.headings, params)
    return Setup(name=r.model, model=model, step=step, params=params, z=z0.copy(), z0=z0,
                 y=np.zeros_like(scn.x0), saturated=np.zeros(scn.n_robots, dtype=np.bool_))


def initial_states(model: models.Model, x0, headings, params) -> np.ndarray:
    """(N, S): each robot's state from its point ``x0`` (N, n) [m] and heading [rad] (0 if not given)."""
    n_robots, dims = x0.shape
    size = model.state_size(dims)
    out = np.zeros((n_robots, size))
    for i in range(n_robots):
        z = model.initial(x0[i], headings[i] if headings else 0.0, params)
        if z.shape != (size,) or not np.isfinite(z).all():
            raise PluginError(f"robot model {model.name!r}: its start gave {z.shape} values (or not finite), "
                              f"its state has {size}")
        out[i] = z
    return out


def resolve(name: str, base_dir: str = "") -> models.Model:
    """The robot model ``name`` (:func:`etswarm.scenario.plugins.robot_model`)."""
    return plugins.robot_model(name, base_dir)


@lru_cache(maxsize=64)
def compiled(name: str, base_dir: str = "") -> models.Compiled:
    """The model's step compiled for :data:`etswarm.maths.robots.SIGNATURE` and tried once."""
    model = resolve(name, base_dir)
    return compiling.compile_plugin("robot model", name, model.step, models.Compiled, "(z, u, dt, params, y)")


class Bodies:
    """The plant's robots in a distributed run (lockstep and realtime): each step's integration of their
    model, as the batch kernel does it, and its records."""

    def __init__(self, setup: Setup, scn):
        self.setup, self.dt = setup, scn.dt
        self.state = np.zeros((scn.steps + 1, *setup.z.shape))  # (K+1, N, S)
        self.state[0] = setup.z
        self.saturated = np.zeros((scn.steps + 1, scn.n_robots), dtype=np.bool_)
        self.saturated_steps = np.zeros(scn.n_robots, dtype=np.int64)
        self._advance = None

    @property
    def z(self) -> np.ndarray:
        """(N, S) every robot's state now."""
        return self.setup.z

    def step(self, k: int, u, x) -> None:
        """From step k to k+1 under the applied inputs ``u`` (N, n) [m/s]; writes the points into ``x`` (N, n)."""
        s = self.setup
        args = (s.step, s.z, np.ascontiguousarray(u, dtype=np.float64), self.dt, s.params, s.y, s.saturated)
        if self._advance is None:  # (typed once: the step pointer made numba's dispatch cost more than the step)
            self._advance = fastcall.resolve(models.advance, args)
        self._advance(*args)
        x[...] = s.y
        self.saturated[k] = s.saturated
        self.saturated_steps += s.saturated
        if k + 1 < len(self.state):
            self.state[k + 1] = s.z

    def record(self, steps_done: int):
        from etswarm.engine.record import RobotRecord

        return RobotRecord(self.setup.name, self.setup.heading, self.saturated_steps.copy(),
                           self.state[:steps_done], self.saturated[:steps_done])


def bodies(scn) -> Bodies | None:
    """The plant's :class:`Bodies` of ``scn``; None for single integrators."""
    s = setup(scn)
    return None if s is None else Bodies(s, scn)


class OwnRobot:
    """An agent's copy of its own robot (M = 1): what its trigger of step k+1 takes as its position is where the
    model takes the robot, from where the plant says it is now (:func:`etswarm.maths.robots.follow`)."""

    def __init__(self, setup: Setup, robot: int, x0):
        self.step, self.params = setup.step, setup.params
        self.z = np.ascontiguousarray(setup.z0[robot:robot + 1]).copy()  # (1, S)
        self.y = np.ascontiguousarray(x0[robot:robot + 1]).copy()  # (1, n): the point the plant reports now
        self.saturated = np.zeros(1, dtype=np.bool_)

    def place(self, z, x_own) -> None:
        """A fresh agent's robot: the plant's state ``z`` (S,) and point ``x_own`` (n,) [m]."""
        self.z[0] = z
        self.y[0] = x_own

    def kernel_args(self):
        return self.step, self.params, self.z, self.y, self.saturated

    def copy(self) -> "OwnRobot":
        twin = OwnRobot.__new__(OwnRobot)
        twin.step, twin.params = self.step, self.params
        twin.z, twin.y, twin.saturated = self.z.copy(), self.y.copy(), self.saturated.copy()
        return twin
