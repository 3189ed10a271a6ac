"""Many seeds of one scenario (``etswarm simulate --seeds K``): each seed's figures, their mean, spread and 95 %
interval, and the errors over time as a mean with a band.

A seed drives everything random in a run (the link model's draws, the noise,
random initial conditions: :mod:`etswarm.maths.noise`), so an ensemble over seeds is
what a loss or noise experiment reports. The seeds run in the batch engine,
spread over worker processes; :mod:`etswarm.maths.stats` gives the intervals.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from etswarm.engine import batch
from etswarm.engine.summary import figures
from etswarm import scenario
from etswarm.maths import stats
from etswarm.maths.analysis import design

FIGURES = ("broadcasts", "broadcast_ratio", "final_estimation_error", "max_estimation_error",
           "final_centroid_error", "final_formation_error", "integral_estimation_error", "converged")
NETWORK_FIGURES = ("delivered", "lost")  # with a link model: messages delivered, and lost, cut or dropped
NOT_DELIVERED = ("lost", "cut", "dropped")  # what did not get through (stale ones did, superseded)
SERIES = ("worst_estimation_error", "centroid_error", "formation_error")  # over time, per seed [m]


def figures_of(res) -> dict:
    """One run's figures, as ``summary.json`` and a sweep's row give them."""
    f = figures(res)
    return {"broadcasts": f["broadcasts_total"], "broadcast_ratio": f["broadcast_ratio"],
            "final_estimation_error": max(f["final"]["estimation_error"]) if f["final"]["estimation_error"] else None,
            "max_estimation_error": max(f["max_estimation_error"]) if f["max_estimation_error"] else None,
            "final_centroid_error": f["final"]["centroid_error"], "final_formation_error": f["final"]["formation_error"],
            "integral_estimation_error": f["integral_estimation_error"], "converged": f["converged"]}


def _one(job):
    scn, dsg = job
    res = batch.BatchEngine(scn, dsg=dsg).run()
    series = {"worst_estimation_error": res.estimation_error.max(axis=1), "centroid_error": res.centroid_error,
              "formation_error": res.formation_error}
    figs = figures_of(res)
    if scn.network.active and res.network:
        totals = res.network["totals"]
        figs["delivered"] = totals["delivered"]
        figs["lost"] = sum(totals[c] for c in NOT_DELIVERED)
    return scn.seed, figs, series, res.complete


@dataclasses.dataclass
class Ensemble:
    base: object  # the scenario of the first seed
    seeds: list
    rows: list  # per seed: {"seed": s, **figures}
    series: dict  # name -> (S, K+1) [m]
    complete: bool
    planned: int = 0  # seeds asked for (more than ``seeds`` when interrupted)

    def summary(self) -> dict:
        """Each figure's interval over the seeds, and what the ensemble is."""
        scn = self.base
        out = {"ensemble": True, "source": scn.source, "name": scn.name, "mode": "batch", "trigger": scn.trigger.kind,
               "tasks": scn.tasks_name, "n_robots": scn.n_robots, "dims": scn.dims, "dt": scn.dt,
               "steps": scn.steps, "tolerance": scn.tolerance, "seeds": list(self.seeds), "complete": self.complete,
               "position_std": scn.position_std, "input_std": scn.input_std,
               "seeds_planned": self.planned}
        names = FIGURES + tuple(f for f in NETWORK_FIGURES if self.rows and f in self.rows[0])
        out["figures"] = {name: stats.interval([r[name] for r in self.rows]) for name in names if name != "converged"}
        out["converged_seeds"] = sum(bool(r["converged"]) for r in self.rows)
        out["converged"] = bool(self.rows) and out["converged_seeds"] == len(self.rows)
        if scn.network.active:
            from etswarm.network import accounting

            out["network"] = {"faults": accounting.fault_timeline(scn)}
        return out


def run(config, seeds, *, overrides=(), trigger=None, tasks=None, jobs: int = 1, progress=None) -> Ensemble:
    """Run the scenario ``config`` (a file or bundled name, a dict or a Scenario) once per seed (each run the batch
    engine's, as ``etswarm simulate --set seed=S``).

    A Ctrl-C stops the ensemble: the seeds done so far come back, ``complete`` False."""
    raw, name = scenario.raw_of(config)
    base_dir = scenario.folder_of(config)
    scns = [scenario.load(data=raw, source=name, overrides=[*overrides, f"seed={int(s)}"], trigger=trigger,
                          tasks=tasks, base_dir=base_dir) for s in seeds]
    dsg = design(scns[0])  # (the seed changes no design quantity)
    jobs_list = [(s, dsg) for s in scns]
    results = []

    def done(r):
        results.append(r)
        if progress:
            progress(len(results), len(scns))

    try:
        if jobs > 1 and len(scns) > 1:
            import multiprocessing

            done(_one(jobs_list[0]))  # loads the compiled kernel once, before the workers are forked
            with multiprocessing.get_context("fork").Pool(min(jobs, len(scns) - 1), initializer=_worker) as pool:
                for r in pool.imap(_one, jobs_list[1:]):
                    done(r)
        else:
            for j in jobs_list:
                done(_one(j))
    except KeyboardInterrupt:
        if not results:
            raise
    kept = [int(s) for s, *_ in results]
    rows = [{"seed": int(s), **f} for s, f, _, _ in results]
    n = min(len(ser["centroid_error"]) for _, _, ser, _ in results)
    series = {name: np.stack([ser[name][:n] for _, _, ser, _ in results]) for name in SERIES}
    return Ensemble(base=scns[0], seeds=kept, rows=rows, series=series, planned=len(scns),
                    complete=len(results) == len(scns) and all(c for *_, c in results))


def _worker():
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent stops the pool; a worker must not die mid-result


def same_everywhere(ens: Ensemble) -> bool:
    """Every seed gave the same figures: the scenario draws nothing random."""
    keys_ = [k for k in FIGURES]
    return len(ens.rows) > 1 and all([r[k] for k in keys_] == [ens.rows[0][k] for k in keys_] for r in ens.rows)
