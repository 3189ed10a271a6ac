"""Parameter sweeps: the messages-versus-error trade-off (thesis ch. 4: "tuning of these parameters is crucial").

A sweep is the grid of every ``--param KEY=SPEC``. Points that differ only in
numbers (gains, trigger parameters, initial conditions ...) share a structure
and run together in one compiled call of the batch engine with a batch
dimension (:func:`etswarm.engine.points.run_points`); ``jobs`` spreads chunks of
points over processes, or over a Ray cluster. Each row holds the same figures
as the ``summary.json`` of ``etswarm simulate`` for that point alone.
"""

from __future__ import annotations

import itertools
import logging
import math
import os
import time
from dataclasses import dataclass

import numpy as np
import tomli_w

from etswarm.engine import batch, ensemble, points as point_kernel
from etswarm.maths import detection, graph as graphs, stats, trigger as triggers
from etswarm import resources, scenario
from etswarm.maths.analysis import design
from etswarm.errors import ScenarioError, SweepSpecError
from etswarm.maths.metrics import N_AGG
from etswarm.engine.record import RunResult

logger = logging.getLogger(__name__)

ROW_FIGURES = ensemble.FIGURES  # the figures of a row, as summary.json holds them
#: a row's detection figures (summary.json's ``detection``), in a sweep of a scenario with ``[detection]``
DETECTION_FIGURES = ("false_alarms", "detection_delay_s")
CHUNK = 32  # points per compiled call, the unit of progress and of distribution


def parse_param(text: str) -> tuple[str, list]:
    """``KEY=SPEC`` -> ``(key, values)``.

    SPEC is a list ``0.1,0.3,0.5`` (each item read as TOML, a bare word a
    string), a range ``start:stop:count`` or ``log:start:stop:count``.
    """
    if "=" not in text:
        raise SweepSpecError(f"--param expects KEY=SPEC, got {text!r}")
    key, spec = (s.strip() for s in text.split("=", 1))
    if not key or not spec:
        raise SweepSpecError(f"--param {text!r}: empty key or spec")
    where = f"--param {key}={spec}"
    if ":" in spec:
        parts = spec.split(":")
        log = parts[0] == "log"
        nums = parts[1:] if log else parts
        if len(nums) != 3:
            form = "log:start:stop:count" if log else "start:stop:count (or log:start:stop:count)"
            raise SweepSpecError(f"{where}: a range is {form}")
        try:
            start, stop = float(nums[0]), float(nums[1])
            count = int(nums[2])
        except ValueError:
            raise SweepSpecError(f"{where}: start and stop must be numbers and count an integer") from None
        if count < 1:
            raise SweepSpecError(f"{where}: count must be >= 1")
        if log:
            if start <= 0 or stop <= 0:
                raise SweepSpecError(f"{where}: a log range needs start and stop > 0")
            values = np.geomspace(start, stop, count)
        else:
            values = np.linspace(start, stop, count)
        values = [float(f"{v:.12g}") for v in values]  # 0.6, not linspace's 0.6000000000000001
        if all(_is_int(t) for t in nums[:2]) and all(v.is_integer() for v in values):
            return key, [int(v) for v in values]  # integer ends, integer steps: integers (a period, a count)
        return key, values
    values = [scenario.parse_value(v.strip()) for v in spec.split(",") if v.strip()]
    if not values:
        raise SweepSpecError(f"{where}: no values")
    return key, values


def _is_int(text: str) -> bool:
    try:
        int(text)
    except ValueError:
        return False
    return True


def toml_value(v) -> str:
    """``v`` written as a TOML value (what ``--set KEY=VALUE`` reads back)."""
    return tomli_w.dumps({"v": v}).split("=", 1)[1].strip()


@dataclass
class Point:
    index: int
    values: dict  # swept key -> value
    scn: object  # None: the point is not a valid scenario (``error`` says why)
    dsg: object
    error: str | None = None
    seed: int | None = None  # the seed of this run of the point (--seeds)
    frame_bytes: int | None = None  # a broadcast's frame on a shared channel [bytes]


def build_points(config, params: list[tuple[str, list]], *, trigger=None, tasks=None, overrides=(),
                 seeds=None, frame_bytes=None) -> list[Point]:
    """Validate every grid point of the scenario ``config`` (a file or bundled name, a dict or a Scenario:
    :func:`etswarm.scenario.raw_of`) and compute its design quantities. A point that fails validation is kept,
    marked with its reason (``Point.error``): it becomes a row that says so. ``seeds``: each point once per
    seed (its ``seed`` overridden), in order. ``frame_bytes(scn)``: a broadcast's frame [bytes] on a point's
    shared channel (:func:`etswarm.app.api.frame_bytes`).

    Raises :class:`etswarm.errors.ScenarioError` when no point of the grid is valid (one line, the first
    point's reason)."""
    raw, name = scenario.raw_of(config)
    base_dir = scenario.folder_of(config)
    keys_ = [k for k, _ in params]
    count = math.prod(len(vals) for _, vals in params) * (len(seeds) if seeds else 1)
    resources.check(f"a sweep of {count} points", count * resources.SWEEP_POINT_BYTES,
                    hint="sweep fewer points at a time")
    if len(set(keys_)) != len(keys_):
        raise SweepSpecError("each key may be swept by one --param only")
    if seeds and "seed" in keys_:
        raise SweepSpecError("--seeds and --param seed=... both set the seed: give one")
    designs = {}
    points = []
    for combo in itertools.product(*[vals for _, vals in params]):
        values = dict(zip(keys_, combo))
        for seed in (seeds or [None]):
            sets = list(overrides) + [f"{k}={toml_value(v)}" for k, v in values.items()]
            if seed is not None:
                sets.append(f"seed={int(seed)}")
            at = ", ".join(f"{k} = {v!r}" for k, v in values.items())
            try:
                scn = scenario.load(data=raw, source=name, overrides=sets, trigger=trigger, tasks=tasks,
                                    base_dir=base_dir)
                scenario.require_shared_alone(scn)
                frame = None
                if scn.model.channel.kind == "shared":
                    if frame_bytes is None:
                        raise ScenarioError(f"{name}: a shared channel needs its frame's size (etswarm.sweep knows it)")
                    frame = frame_bytes(scn)
                t = scn.trigger
                lyap = t.kind == "lyapunov"
                dkey = (scn.ko, scn.k1, scn.k2, scn.s1, scn.s2, scn.adjacency.tobytes(), t.kind,
                        (t.sigma, t.d, t.mu) if lyap else None, t.epsilon if t.kind == "estimation_error" else None)
                if dkey not in designs:
                    designs[dkey] = design(scn)
            except ScenarioError as exc:
                reason = str(exc).removeprefix(f"{name}: ")
                points.append(Point(len(points), values, None, None, error=reason, seed=seed))
                continue
            typed = {k: _resolved(scn.model, k, v) for k, v in values.items()}  # (a seed swept as 0.0 is 0)
            points.append(Point(len(points), typed, scn, designs[dkey], seed=seed, frame_bytes=frame))
    if all(p.error for p in points):
        first = points[0]
        at = ", ".join(f"{k} = {v!r}" for k, v in first.values.items())
        raise ScenarioError(f"no point of the sweep is valid; the first ({at}): {first.error}")
    return points


def _resolved(model, key: str, fallback):
    """The value of dotted ``key`` as the validated scenario holds it (its type: an int key gives an int)."""
    node = model
    for part in key.split("."):
        node = getattr(node, part, None) if not isinstance(node, dict) else node.get(part)
        if node is None:
            return fallback
    return node if isinstance(node, int | float | str | bool) else fallback


def _structure(scn):
    return (scn.n_robots, scn.dims, scn.steps, scn.dt, scn.adjacency.tobytes(), scn.trigger.kind, scn.s1, scn.s2)


def _vectorised(t) -> bool:
    """Whether the sweeps' kernel (:mod:`etswarm.engine.points`) runs trigger table ``t``: a built-in kind,
    checked every step, static."""
    return t.kind in triggers.BUILTIN and t.check_every == 1 and t.dynamic is None


def pack(points: list[Point]) -> dict:
    """Arrays of one chunk of same-structure points, ready for :func:`run_packed` (plain numpy: picklable)."""
    scn0 = points[0].scn
    topo = graphs.topology(scn0.adjacency)
    t = scn0.times()
    paths, path_idx = [], []
    for p in points:
        key = (p.scn.path_kind, p.scn.path_start.tobytes(), p.scn.path_goal.tobytes(), p.scn.path_duration)
        if key not in [k for k, _ in paths]:
            paths.append((key, p.scn.desired_centroid(t)))
        path_idx.append([k for k, _ in paths].index(key))
    return {
        "n_steps": scn0.steps, "dt": scn0.dt, "kind": triggers.KIND_CODES.get(scn0.trigger.kind, -1), "s1": float(scn0.s1), "s2": float(scn0.s2),
        "params": np.stack([triggers.parameters(p.scn.trigger, lambda_m=p.dsg.lambda_M, mu=p.dsg.mu) for p in points]),
        "gains": np.array([[p.scn.ko, p.scn.k1, p.scn.k2] for p in points]),
        "path_idx": np.array(path_idx, dtype=np.int64),
        "s1d_u": np.ascontiguousarray(np.stack([v[0] for _, v in paths])),
        "s1d_dot_u": np.ascontiguousarray(np.stack([v[1] for _, v in paths])),
        "offsets": np.stack([p.scn.offsets for p in points]),
        "x0": np.stack([p.scn.x0 for p in points]),
        "xhat0": np.stack([p.scn.xhat0 for p in points]),
        "ids": np.arange(scn0.n_robots, dtype=np.int64), "in_ptr": topo.in_ptr, "link_src": topo.link_src,
        "out_ptr": topo.out_ptr, "out_links": topo.out_links,
        # points with a network model or noise run one by one through the engine (their draws differ), and so do
        # those whose trigger the vectorised kernel does not hold (a plug-in, a periodic or dynamic variant)
        "scenarios": [(p.scn, p.dsg, p.frame_bytes) for p in points]
        if any(p.scn.network.active or p.frame_bytes is not None or p.scn.position_std or p.scn.input_std or p.scn.detection is not None
               or (p.scn.actuator is not None and p.scn.actuator.any) or not _vectorised(p.scn.trigger)
               for p in points) else None,
    }


def run_packed(a: dict) -> dict:
    """Run one packed chunk; returns per-point counters, aggregates and final errors."""
    n_points, n_robots = a["x0"].shape[0], a["x0"].shape[1]
    out = {"counts": np.zeros((n_points, n_robots), dtype=np.int64), "agg": np.zeros((n_points, n_robots + N_AGG)),
           "final_est": np.zeros((n_points, n_robots)), "final_c": np.zeros(n_points), "final_f": np.zeros(n_points)}
    # arrays that came through a Ray object store are read-only: the kernel wants its own writable copies
    a = {k: (np.array(v) if isinstance(v, np.ndarray) and not v.flags.writeable else v) for k, v in a.items()}
    t0 = time.perf_counter()
    if a.get("scenarios"):
        out["detection"] = [None] * n_points
        for p, (scn, dsg, frame) in enumerate(a["scenarios"]):
            res = batch.BatchEngine(scn, dsg=dsg, keep_history=False, frame_bytes=frame).run()
            out["counts"][p], out["agg"][p] = res.counts, res.aggregates
            if res.alarm is not None:
                d = detection.summary(res.alarm, scn.dt, scn.actuator, scn.steps)
                out["detection"][p] = {k: d[k] for k in DETECTION_FIGURES}
            out["final_est"][p], out["final_c"][p], out["final_f"][p] = (
                res.estimation_error[-1], res.centroid_error[-1], res.formation_error[-1])
    else:
        point_kernel.run_points(a["n_steps"], a["dt"], a["kind"], a["params"], a["gains"], a["s1"], a["s2"],
                          a["path_idx"], a["s1d_u"], a["s1d_dot_u"], a["offsets"], a["x0"], a["xhat0"], a["ids"],
                          a["in_ptr"], a["link_src"], a["out_ptr"], a["out_links"], out["counts"], out["agg"],
                          out["final_est"], out["final_c"], out["final_f"])
    out["wall_s"] = time.perf_counter() - t0
    return out


def prime(a: dict) -> None:
    """Load (or compile) the sweep kernel for these array types with a one-step, one-point run."""
    one = {k: (v[:1] if k in ("params", "gains", "path_idx", "offsets", "x0", "xhat0", "scenarios") and v is not None
               else v) for k, v in a.items()}
    one["n_steps"] = 1
    run_packed(one)


def _row(point: Point, out: dict, j: int) -> dict:
    """One sweep row, from the same figures :func:`etswarm.engine.summary.figures` gives ``summary.json``."""
    scn = point.scn
    t = scn.times()
    res = RunResult(
        scenario=scn, design=point.dsg, t=t, x=np.zeros((1, scn.n_robots, scn.dims)),
        estimation_error=out["final_est"][j:j + 1], centroid_error=out["final_c"][j:j + 1],
        formation_error=out["final_f"][j:j + 1], fired=np.zeros((1, scn.n_robots), bool),
        last_update=np.zeros((1, scn.n_robots)), delta_norm=np.zeros((1, scn.n_robots)),
        threshold=np.zeros((1, scn.n_robots)), xhat_rec=np.zeros((0,)), rec_every=0, steps_done=scn.steps + 1,
        wall_time_s=0.0, complete=True, aggregates=out["agg"][j], counts=out["counts"][j])
    det = out.get("detection", [None] * (j + 1))[j] or {}
    return {**point.values, **_seed(point), "error": None, **ensemble.figures_of(res), **det}


def chunks(points: list[Point], size: int = CHUNK) -> list[list[Point]]:
    """Same-structure groups, cut into chunks of at most ``size`` points."""
    groups: dict = {}
    for p in points:
        groups.setdefault(_structure(p.scn), []).append(p)
    out = []
    for g in groups.values():
        out += [g[i:i + size] for i in range(0, len(g), size)]
    return out


def run(points: list[Point], *, jobs: int = 1, backend: str = "local", progress=None) -> list[dict]:
    """Run every valid point; rows come back in grid order (an invalid point's row holds its ``error``)."""
    rows: dict[int, dict] = {p.index: {**p.values, **_seed(p), "error": p.error} for p in points if p.error}
    valid = [p for p in points if not p.error]
    parts = chunks(valid, size=max(1, min(CHUNK, math.ceil(len(valid) / (2 * max(jobs, 1))))))
    packed = [pack(c) for c in parts]
    done = len(rows)

    def collect(c, out):
        nonlocal done
        for j, p in enumerate(c):
            rows[p.index] = _row(p, out, j)
        done += len(c)
        if progress:
            progress(done, len(points))

    if backend == "ray":
        import ray

        if not ray.is_initialized():
            ray.init(address=os.environ.get("RAY_ADDRESS"), include_dashboard=False, log_to_driver=False,
                     configure_logging=False)
        remote = ray.remote(run_packed)
        futures = {remote.remote(a): c for a, c in zip(packed, parts)}
        pending = list(futures)
        while pending:
            ready, pending = ray.wait(pending, num_returns=1)
            collect(futures[ready[0]], ray.get(ready[0]))
    elif jobs > 1 and len(parts) > 1:
        import multiprocessing

        prime(packed[0])  # load the compiled kernel once, before the workers are forked
        ctx = multiprocessing.get_context("fork")
        with ctx.Pool(min(jobs, len(parts))) as pool:
            for i, out in pool.imap_unordered(_indexed_run, list(enumerate(packed))):
                collect(parts[i], out)
    else:
        for c, a in zip(parts, packed):
            collect(c, run_packed(a))
    return [rows[i] for i in range(len(points))]


def _seed(point: Point) -> dict:
    return {} if point.seed is None else {"seed": int(point.seed)}


def _indexed_run(item):
    i, a = item
    return i, run_packed(a)


def pareto_front(cost_a, cost_b) -> np.ndarray:
    """Mask of the points no other point beats in both costs (both minimised)."""
    a, b = np.asarray(cost_a, float), np.asarray(cost_b, float)
    le = (a[None, :] <= a[:, None]) & (b[None, :] <= b[:, None])  # [i, j]: j is no worse than i in both
    lt = (a[None, :] < a[:, None]) | (b[None, :] < b[:, None])  # [i, j]: j is better than i in one
    return ~np.any(le & lt, axis=1)


def front_mask(rows: list[dict], error_key: str) -> np.ndarray:
    """The Pareto front (broadcast ratio against ``error_key``, both minimised) among the converged points with
    finite figures only: a point that did not converge is never on it (for a detection figure, whose runs have
    a fault and need not converge, every point with finite figures counts)."""
    need = error_key not in DETECTION_FIGURES
    ok = np.array([(bool(r.get("converged")) or not need) and _finite(r.get("broadcast_ratio"))
                   and _finite(r.get(error_key)) for r in rows])
    mask = np.zeros(len(rows), dtype=bool)
    idx = np.flatnonzero(ok)
    if idx.size:
        mask[idx] = pareto_front([rows[i]["broadcast_ratio"] for i in idx], [rows[i][error_key] for i in idx])
    return mask


def _finite(v) -> bool:
    return v is not None and not isinstance(v, bool) and math.isfinite(float(v))


DEFAULT_BUDGET_FACTOR = 1.5  # default budget: converged, and an integral error within this of the best one


def parse_budget(specs) -> dict:
    """``--budget FIGURE=MAX`` (repeatable) -> ``{figure: max}``."""
    out = {}
    for spec in specs:
        key, _, value = spec.partition("=")
        key = key.strip()
        if key not in ROW_FIGURES + DETECTION_FIGURES or key in ("converged", "broadcasts", "broadcast_ratio"):
            raise SweepSpecError(f"--budget {spec!r}: a budget is an error or detection figure at most a value, "
                                 "one of " + ", ".join([f for f in ROW_FIGURES if "error" in f] + list(DETECTION_FIGURES)))
        try:
            out[key] = float(value)
        except ValueError:
            raise SweepSpecError(f"--budget {spec!r}: {value!r} is not a number") from None
    return out


def budget_of(rows: list[dict], budget: dict) -> tuple[dict, str]:
    """The budget the best point must keep (the user's, else the default), and its words."""
    if budget:
        return budget, ", ".join(f"{k} <= {v:g}" for k, v in budget.items())
    ok = [r["integral_estimation_error"] for r in rows if r.get("converged") and _finite(r.get("integral_estimation_error"))]
    if not ok:
        return {}, "none (no point converged)"
    limit = DEFAULT_BUDGET_FACTOR * min(ok)
    return {"integral_estimation_error": limit}, (f"integral_estimation_error <= {limit:.4g}, the default: "
                                                  f"{DEFAULT_BUDGET_FACTOR:g} x the smallest among the converged")


def best_point(rows: list[dict], budget: dict | None = None, objective: str | None = None) -> int | None:
    """Index of the converged point with the fewest broadcasts whose figures keep ``budget`` ({figure: max};
    ties: the smaller integral error), or None. With a detection ``objective`` (a sweep of a faulty run, which
    need not converge): the point with the smallest objective within the budget."""
    budget = budget or {}
    detect = objective in DETECTION_FIGURES
    ok = [i for i, r in enumerate(rows) if (r.get("converged") or detect) and not r.get("error")
          and all(_finite(r.get(k)) and r[k] <= v for k, v in budget.items())
          and (not detect or _finite(r.get(objective)))]
    if not ok:
        return None
    if detect:
        return min(ok, key=lambda i: (rows[i][objective], rows[i]["broadcasts"]))
    return min(ok, key=lambda i: (rows[i]["broadcasts"], rows[i]["integral_estimation_error"]))


def on_boundary(rows: list[dict], best: int, params: list[tuple[str, list]]) -> list[str]:
    """The swept numeric keys whose best value is the smallest or largest swept: the best point may lie outside
    the range."""
    out = []
    for key, values in params:
        nums = [v for v in values if isinstance(v, int | float) and not isinstance(v, bool)]
        if len(nums) < 2 or key not in rows[best]:
            continue
        v = rows[best][key]
        if v in (min(nums), max(nums)):
            out.append(f"{key} = {v!r} is the {'largest' if v == max(nums) else 'smallest'} swept")
    return out


def aggregate(rows: list[dict], keys_: list[str]) -> list[dict]:
    """Rows of a sweep run over seeds, one per point: each figure's mean, standard deviation and 95 % interval
    (``<figure>_std``, ``<figure>_ci95_lo``/``_hi``), ``converged`` only if every seed converged."""
    groups: dict = {}
    for r in rows:
        groups.setdefault(tuple(repr(r[k]) for k in keys_), []).append(r)
    out = []
    for group in groups.values():
        head = {k: group[0][k] for k in keys_}
        errors = [r["error"] for r in group if r.get("error")]
        if errors:
            out.append({**head, "error": errors[0], "seeds": len(group)})
            continue
        row = {**head, "error": None, "seeds": len(group)}
        for fig in ROW_FIGURES + tuple(f for f in DETECTION_FIGURES if all(_finite(r.get(f)) for r in group)):
            if fig == "converged":
                row[fig] = all(r[fig] for r in group)
                continue
            iv = stats.interval([r[fig] for r in group])
            row[fig] = iv["mean"]
            row[f"{fig}_std"] = iv["std"]
            row[f"{fig}_ci95_lo"], row[f"{fig}_ci95_hi"] = iv["ci95"] or (None, None)
        out.append(row)
    return out
