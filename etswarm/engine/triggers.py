"""The trigger a scenario names, ready for a kernel: its compiled function, parameters, state and variants.

One place for the batch engine, the sweeps (which run such points through
it) and every agent process (:class:`etswarm.engine.local.LocalAgent`), so all
of them call the same function with the same numbers. A built-in kind is one
of :data:`etswarm.maths.trigger.BUILTIN`; a plug-in is compiled here for
:data:`etswarm.maths.trigger.SIGNATURE` and tried once on zeros, so a trigger
that does not compile or returns the wrong type is one line naming it, before
any run.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from etswarm.engine import compiling
from etswarm.errors import PluginError
from etswarm.maths import trigger as triggers
from etswarm.scenario import plugins


@dataclass
class Setup:
    """What a kernel takes of the trigger for M agents (see :func:`etswarm.maths.trigger.evaluate`)."""

    trig: triggers.Compiled
    params: np.ndarray  # (P,)
    state: np.ndarray  # (M, S), every agent's own
    state0: np.ndarray  # (M, S): what a fresh agent (a crash fault's restart) starts from
    check_every: int
    dyn: tuple | None  # (coefficients (4,), η (M,)) of the dynamic variant, or None (η0 is coefficients[3])

    def kernel_args(self):
        """``(trig, check_every, params, state, state0, dyn)``: the kernels' trigger arguments."""
        return self.trig, self.check_every, self.params, self.state, self.state0, self.dyn


def setup(scn, dsg, n_agents: int) -> Setup:
    """The trigger of ``scn`` with the design quantities ``dsg`` (:class:`etswarm.maths.analysis.Design`), for
    ``n_agents`` agents. PluginError for a plug-in that cannot be used."""
    t = scn.trigger
    if t.kind in triggers.BUILTIN:
        trig = _builtin(t.kind)
        params = triggers.parameters(t, lambda_m=dsg.lambda_M, mu=dsg.mu, n_robots=scn.n_robots)
        width = 0
    else:
        plugin = plugins.resolve(t.kind, scn.trigger_dir)
        trig = compiled(t.kind, scn.trigger_dir)
        params = plugin.pack(t.plugin_given(), {"lambda_m": dsg.lambda_M, "mu": dsg.mu or 0.0,
                                                 "n_robots": float(scn.n_robots), "dt": scn.dt})
        width = plugin.state
    state = np.zeros((n_agents, width))
    dyn = None
    if t.dynamic is not None:
        d = t.dynamic
        coef = triggers.dynamic_coefficients(d.beta, d.theta, d.eta0, t.check_every * scn.dt)
        dyn = (coef, np.full(n_agents, d.eta0))
    return Setup(trig=trig, params=params, state=state, state0=state.copy(), check_every=int(t.check_every),
                 dyn=dyn)


@lru_cache(maxsize=None)
def _builtin(kind: str) -> triggers.Compiled:
    return triggers.builtin(kind)


@lru_cache(maxsize=64)
def compiled(kind: str, base_dir: str = "") -> triggers.Compiled:
    """The plug-in ``kind`` compiled for the trigger signature and tried once; PluginError, one line naming it,
    if it does not compile or does not return ``(fire, level)``."""
    plugin = plugins.resolve(kind, base_dir)
    trig = compiling.compile_plugin("trigger", kind, plugin.function, triggers.Compiled,
                                    "(k, t, xhat, last, x_own, i, params, state)")
    _try(kind, trig, plugin)
    return trig


def _try(kind: str, trig: triggers.Compiled, plugin: triggers.Plugin) -> None:
    """One call on zeros, in the types the kernels pass: it must come back as (bool, float)."""
    xhat = np.zeros((2, 2))
    try:
        out = trig.dispatcher(0, 0.0, xhat, xhat.copy(), np.zeros(2), 0, np.zeros(len(plugin.params)),
                              np.zeros(plugin.state))
    except Exception as exc:
        raise PluginError(f"trigger {kind!r} failed on a first call: {type(exc).__name__}: {exc}") from None
    if not (isinstance(out, tuple) and len(out) == 2 and isinstance(out[0], (bool, np.bool_))
            and isinstance(out[1], float)):
        raise PluginError(f"trigger {kind!r} returned {out!r}; a trigger returns (fire: bool, level: float)")
