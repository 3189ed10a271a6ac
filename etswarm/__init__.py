"""etswarm: event-triggered controller-observer swarms, in one process or one process per robot over Zenoh.

The Python API (the command line ``etswarm`` calls the same functions)::

    import etswarm

    scn = etswarm.load("thesis", trigger="lyapunov", duration=6.0)   # a file, a bundled name, or a dict
    run = etswarm.simulate(scn)             # the batch engine: run.t (K+1,) [s], run.x (K+1, N, n) [m], ...
    run.summary["broadcasts_total"], run.converged
    run.save("runs/mine")                   # a run folder: summary.json, timeseries.npz, plots/
    fig = run.figure("paths")               # a matplotlib Figure (a notebook shows it)
    again = etswarm.open_run("runs/mine")   # a run folder read back
    etswarm.analyze(scn)["lambda_M"]        # design-time analysis (2.51)
    table = etswarm.sweep(scn, {"trigger.sigma": "0.1:0.9:9"})      # rows of figures
    seeds = etswarm.ensemble(scn, 10)       # the scenario over seeds 0..9
    live = etswarm.launch(scn)              # plant + one agent process per robot over Zenoh, lockstep
    etswarm.examples()                      # the bundled scenarios' names

    @etswarm.trigger(params={"level": 0.05})   # your own trigger: trigger.kind = "mymodule:mine"
    def mine(k, t, xhat, last, x_own, i, params, state):
        ...                                     # return (fire, level); docs/guide/plugins.md
    etswarm.load("thesis", robots={"model": "unicycle"})   # robots that are not points: docs/guide/robots.md

Shapes are numpy's: N robots in n dimensions, K + 1 samples; units are SI (m, s, m/s). Robots are numbered
1..N in files, messages and figures, and 0-based in arrays. Every error a user can cause is an
:class:`EtswarmError` (a :class:`ScenarioError` for a scenario) with a one-line message.

The names below are loaded on first use, so ``import etswarm`` is quick and loads neither numba nor zenoh.
"""

from etswarm import blasprobe
from etswarm.errors import EtswarmError, PluginError, ScenarioError

blasprobe.install()  # numba's registries would import scipy.linalg (a quarter of a warm run's imports) unasked

__all__ = ["load", "simulate", "open_run", "analyze", "sweep", "ensemble", "launch", "examples", "Run", "Table",
           "Scenario", "trigger", "TriggerPlugin", "robot", "RobotModel", "EtswarmError", "ScenarioError", "PluginError", "__version__"]

_API = {"load", "simulate", "analyze", "sweep", "ensemble", "launch", "examples"}
_RESULTS = {"open_run", "Run", "Table"}


def __getattr__(name):
    if name in _API:
        from etswarm.app import api

        return getattr(api, name)
    if name in _RESULTS:
        from etswarm.outputs import results

        return getattr(results, name)
    if name in ("trigger", "TriggerPlugin"):  # the plug-in interface (etswarm.maths.trigger)
        from etswarm.maths import trigger

        return trigger.plugin if name == "trigger" else trigger.Plugin
    if name in ("robot", "RobotModel"):  # the robot-model interface (etswarm.maths.robots)
        from etswarm.maths import robots

        return robots.robot if name == "robot" else robots.Model
    if name == "Scenario":
        from etswarm.scenario import Scenario

        return Scenario
    if name == "__version__":
        from importlib import metadata

        try:
            return metadata.version("etswarm")
        except metadata.PackageNotFoundError:  # pragma: no cover - a checkout that is not installed
            return "0+unknown"
    raise AttributeError(f"module 'etswarm' has no attribute {name!r}")


def __dir__():
    return sorted(__all__)
