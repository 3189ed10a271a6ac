"""What a run's records say: ``summary.json``'s figures and ``timeseries.npz``'s arrays, from a run's result
(pure computation; :mod:`etswarm.outputs.runfolder` writes them)."""

from __future__ import annotations

import numpy as np

TRIGGER_WORDS = {"always": "continuous communication", "periodic": "periodic broadcasts",
                 "estimation_error": "estimation-error trigger (2.69)", "lyapunov": "Lyapunov trigger (2.86)"}
TASK_WORDS = {"both": "centroid and formation", "centroid": "centroid only", "formation": "formation only",
              "none": "no task"}


def describe(trigger: str, tasks: str) -> str:
    """A run's trigger and tasks in words (``estimation-error trigger (2.69), centroid and formation``)."""
    return f"{TRIGGER_WORDS.get(trigger, f'trigger {trigger}')}, {TASK_WORDS.get(tasks, f'tasks {tasks}')}"


TIMESERIES_KEYS = ("t", "x", "estimation_error", "centroid_error", "formation_error", "fired", "last_update")


def inter_event_times(fired: np.ndarray, dt: float) -> np.ndarray:
    """All intervals between consecutive broadcasts of the same robot [s]."""
    out = [np.diff(np.flatnonzero(fired[:, i])) * dt for i in range(fired.shape[1])]
    return np.concatenate(out) if out else np.zeros(0)


def time_to_converge(err: np.ndarray, t: np.ndarray, tol: float) -> float | None:
    """First time after which ``err`` stays below ``tol`` [s]; None if it never does."""
    above = np.flatnonzero(err >= tol)
    if above.size == 0:
        return float(t[0]) if t.size else None
    if above[-1] + 1 >= t.size:
        return None
    return float(t[above[-1] + 1])


def figures(res) -> dict:
    """The headline figures of a run, from its counters, aggregates and last recorded step.

    Works with or without per-step histories (sweeps keep none), so a sweep's
    row and ``summary.json`` of the same point are the same numbers.
    """
    from etswarm.maths import metrics  # (numba: not imported by the launcher, which only names the run folder)

    scn = res.scenario
    n_robots = scn.n_robots
    agg = res.aggregates
    broadcasts = np.asarray(res.counts).astype(int)
    done = res.steps_done > 0
    final_est = res.estimation_error[-1] if done else None
    final_c = float(res.centroid_error[-1]) if done else None
    final_f = float(res.formation_error[-1]) if done else None
    finals = [float(final_est.max())] if done else []
    if done and scn.s1:
        finals.append(final_c)
    if done and scn.s2:
        finals.append(final_f)
    return {
        "broadcasts": broadcasts.tolist(),
        "broadcasts_total": int(broadcasts.sum()),
        # of the robot-steps done (an interrupted run: the steps it did)
        "broadcast_ratio": float(broadcasts.sum() / (n_robots * max(res.steps_done, 1))),
        "final": {
            "t": float(res.t[res.steps_done - 1]) if done else None,
            "estimation_error": final_est.tolist() if done else None,
            "centroid_error": final_c,
            "formation_error": final_f,
        },
        "max_estimation_error": agg[:n_robots].tolist() if done else None,
        "max_centroid_error": float(agg[n_robots + metrics.AGG_MAX_CENTROID]) if done else None,
        "max_formation_error": float(agg[n_robots + metrics.AGG_MAX_FORMATION]) if done else None,
        "integral_estimation_error": float(agg[n_robots + metrics.AGG_SUM_WORST] * scn.dt) if done else None,
        "converged": bool(finals) and bool(res.complete) and max(finals) < scn.tolerance,
    }


def summarize(res, *, extra: dict | None = None) -> dict:
    """The ``summary.json`` of a :class:`etswarm.engine.batch.RunResult`."""
    scn = res.scenario
    n = res.steps_done
    gaps = inter_event_times(res.fired[:n], scn.dt)
    worst_est = res.estimation_error[:n].max(axis=1) if n else np.zeros(0)
    summary = {
        "name": scn.name,
        "engine": "batch",
        "mode": "batch",
        "complete": bool(res.complete),
        "steps": int(scn.steps),
        "steps_done": int(n),
        "dt": scn.dt,
        "duration_s": scn.duration,
        "n_robots": scn.n_robots,
        "dims": scn.dims,
        "seed": scn.seed,
        "trigger": scn.trigger.kind,
        "tasks": scn.tasks_name,
        "lambda_M": res.design.lambda_M,
        "mu": res.design.mu if scn.trigger.kind == "lyapunov" else None,
        "mu_theory": res.design.mu_theory,
        **figures(res),
        "tolerance": scn.tolerance,
        "time_to_converge_s": {
            "estimation_error": time_to_converge(worst_est, res.t[:n], scn.tolerance),
            "centroid_error": time_to_converge(res.centroid_error[:n], res.t[:n], scn.tolerance),
            "formation_error": time_to_converge(res.formation_error[:n], res.t[:n], scn.tolerance),
        },
        "inter_event_s": {
            "min": float(gaps.min()) if gaps.size else None,
            "median": float(np.median(gaps)) if gaps.size else None,
            "max": float(gaps.max()) if gaps.size else None,
        },
        "wall_time_s": res.wall_time_s,
    }
    if "graph" in scn.extra:  # a generated graph: its kind, its links and what a repair added
        summary["graph"] = dict(scn.extra["graph"])
    if res.network is not None:
        summary["network"] = res.network
    if scn.actuator is not None and scn.actuator.any:
        summary["actuator_faults"] = [dict(f) for f in scn.actuator.described]
    if res.alarm is not None:
        from etswarm.maths import detection  # (numba, as above)

        summary["detection"] = {"settings": scn.detection.describe(),
                                **detection.summary(res.alarm[:n], scn.dt, scn.actuator, scn.steps)}
    summary["robots"] = robots_summary(scn, res.robot)
    summary.update(res.extra)
    if extra:
        summary.update(extra)
    return summary


def robots_summary(scn, record) -> dict:
    """``summary.json``'s ``robots``: the model, its parameters, and how often each robot's input saturated."""
    r = scn.model.robots
    out = {"model": r.model}
    if record is None:
        return out
    from etswarm.maths import robots as models  # (numba: only for a run of such robots)

    model = models.BUILTIN.get(r.model)
    if model is not None:
        out["params"] = {p: float(v) for p, v in zip(model.params, model.pack(r.model_params()))}
    else:
        out["params"] = dict(r.params)
    steps = max(int(scn.steps), 1)
    out["saturated_steps"] = [int(c) for c in record.saturated_steps]
    out["saturated_fraction"] = float(record.saturated_steps.sum() / (steps * scn.n_robots))
    return out


def timeseries(res) -> dict:
    """The arrays of ``timeseries.npz``."""
    n = res.steps_done
    s1d, _ = res.scenario.desired_centroid(res.t[:n])
    return {
        "t": res.t[:n],
        "x": res.x[:n],
        "estimation_error": res.estimation_error[:n],
        "centroid_error": res.centroid_error[:n],
        "formation_error": res.formation_error[:n],
        "fired": res.fired[:n],
        "last_update": res.last_update[:n],
        "delta_norm": res.delta_norm[:n],
        "threshold": res.threshold[:n],
        "desired_centroid": s1d,
        "offsets": res.scenario.offsets,
        "xhat_every": np.array(res.rec_every),
        "xhat": res.xhat_rec,
        **({"missed_messages": res.missed[:n]} if res.missed is not None else {}),
        **({"residual": res.residual[:n]} if res.residual is not None else {}),
        **({"alarm": res.alarm[:n]} if res.alarm is not None else {}),
        **(_robot_series(res.robot, n) if res.robot is not None and res.robot.state is not None else {}),
        **(res.channel or {}),
    }


def _robot_series(record, n: int) -> dict:
    """A model's state (K+1, N, S), whether each step saturated (K+1, N), and the headings (K+1, N) [rad]."""
    out = {"robot_state": record.state[:n], "saturated": record.saturated[:n]}
    headings = record.headings()
    if headings is not None:
        out["heading"] = headings[:n]
    return out


