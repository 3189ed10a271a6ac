"""Parameter sweeps: the messages-versus-error trade-off (thesis ch. 4: "tuning of these parameters is crucial").

A sweep is the grid of every ``--param KEY=SPEC``. Points that differ only in
numbers (gains, trigger parameters, initial conditions ...) share a structure
and run together in one compiled call of the batch engine with a batch
dimension (:func:`etswarm.points.run_points`); ``jobs`` spreads chunks of
points over processes, or over a Ray cluster. Each row holds the same figures
as the ``summary.json`` of ``etswarm simulate`` for that point alone.
"""

from __future__ import annotations

import csv
import itertools
import logging
import math
import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import tomli_w

from etswarm import batch, graph as graphs, points as point_kernel, resources, scenario, trigger as triggers
from etswarm.analysis import design
from etswarm.errors import ScenarioError
from etswarm.metrics import N_AGG
from etswarm.record import RunResult

logger = logging.getLogger(__name__)

ROW_FIGURES = ("broadcasts", "broadcast_ratio", "final_estimation_error", "max_estimation_error",
               "final_centroid_error", "final_formation_error", "integral_estimation_error", "converged")
CHUNK = 32  # points per compiled call, the unit of progress and of distribution


class SweepSpecError(ScenarioError):
    """A ``--param`` that is not ``KEY=SPEC`` with a valid SPEC."""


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
        return key, [float(v) for v in values]
    values = [scenario.parse_value(v.strip()) for v in spec.split(",") if v.strip()]
    if not values:
        raise SweepSpecError(f"{where}: no values")
    return key, values


def toml_value(v) -> str:
    """``v`` written as a TOML value (what ``--set KEY=VALUE`` reads back)."""
    return tomli_w.dumps({"v": v}).split("=", 1)[1].strip()


@dataclass
class Point:
    index: int
    values: dict  # swept key -> value
    scn: object
    dsg: object


def build_points(config, params: list[tuple[str, list]], *, trigger=None, tasks=None, overrides=()) -> list[Point]:
    """Validate every grid point (one clear error naming the point) and compute its design quantities."""
    raw = scenario.read_toml(config)
    keys_ = [k for k, _ in params]
    count = math.prod(len(vals) for _, vals in params)
    resources.check(f"a sweep of {count} points", count * resources.SWEEP_POINT_BYTES,
                    hint="sweep fewer points at a time")
    if len(set(keys_)) != len(keys_):
        raise SweepSpecError("each key may be swept by one --param only")
    designs = {}
    points = []
    for idx, combo in enumerate(itertools.product(*[vals for _, vals in params])):
        values = dict(zip(keys_, combo))
        sets = list(overrides) + [f"{k}={toml_value(v)}" for k, v in values.items()]
        try:
            scn = scenario.load(data=raw, overrides=sets, trigger=trigger, tasks=tasks)
        except ScenarioError as exc:
            at = ", ".join(f"{k} = {v!r}" for k, v in values.items())
            raise ScenarioError(f"sweep point {at}: {str(exc).removeprefix('<data>: ')}") from None
        scn = _with_source(scn, str(config))
        t = scn.trigger
        lyap = t.kind == "lyapunov"
        dkey = (scn.ko, scn.k1, scn.k2, scn.s1, scn.s2, scn.adjacency.tobytes(), t.kind,
                (t.sigma, t.d, t.mu) if lyap else None, t.epsilon if t.kind == "estimation_error" else None)
        if dkey not in designs:
            try:
                designs[dkey] = design(scn)
            except ScenarioError as exc:
                at = ", ".join(f"{k} = {v!r}" for k, v in values.items())
                raise ScenarioError(f"sweep point {at}: {str(exc).split(': ', 1)[-1]}") from None
        points.append(Point(idx, values, scn, designs[dkey]))
    return points


def _with_source(scn, source):
    import dataclasses

    return dataclasses.replace(scn, source=source)


def _structure(scn):
    return (scn.n_robots, scn.dims, scn.steps, scn.dt, scn.adjacency.tobytes(), scn.trigger.kind, scn.s1, scn.s2)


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
        "n_steps": scn0.steps, "dt": scn0.dt, "kind": triggers.KIND_CODES[scn0.trigger.kind], "s1": float(scn0.s1), "s2": float(scn0.s2),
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
        # points with a network model run one by one through the engine (their draws and faults differ)
        "scenarios": [(p.scn, p.dsg) for p in points] if any(p.scn.network.active for p in points) else None,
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
        for p, (scn, dsg) in enumerate(a["scenarios"]):
            res = batch.BatchEngine(scn, dsg=dsg, keep_history=False).run()
            out["counts"][p], out["agg"][p] = res.counts, res.aggregates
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
    """One sweep row, from the same figures :func:`etswarm.runfolder.figures` gives ``summary.json``."""
    from etswarm import runfolder

    scn = point.scn
    t = scn.times()
    res = RunResult(
        scenario=scn, design=point.dsg, t=t, x=np.zeros((1, scn.n_robots, scn.dims)),
        estimation_error=out["final_est"][j:j + 1], centroid_error=out["final_c"][j:j + 1],
        formation_error=out["final_f"][j:j + 1], fired=np.zeros((1, scn.n_robots), bool),
        last_update=np.zeros((1, scn.n_robots)), delta_norm=np.zeros((1, scn.n_robots)),
        threshold=np.zeros((1, scn.n_robots)), xhat_rec=np.zeros((0,)), rec_every=0, steps_done=scn.steps + 1,
        wall_time_s=0.0, complete=True, aggregates=out["agg"][j], counts=out["counts"][j])
    f = runfolder.figures(res)
    return {
        **point.values,
        "broadcasts": f["broadcasts_total"],
        "broadcast_ratio": f["broadcast_ratio"],
        "final_estimation_error": max(f["final"]["estimation_error"]),
        "max_estimation_error": max(f["max_estimation_error"]),
        "final_centroid_error": f["final"]["centroid_error"],
        "final_formation_error": f["final"]["formation_error"],
        "integral_estimation_error": f["integral_estimation_error"],
        "converged": f["converged"],
    }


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
    """Run every point; rows come back in grid order."""
    parts = chunks(points, size=max(1, min(CHUNK, math.ceil(len(points) / (2 * max(jobs, 1))))))
    packed = [pack(c) for c in parts]
    rows: dict[int, dict] = {}
    done = 0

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


def _indexed_run(item):
    i, a = item
    return i, run_packed(a)


def pareto_front(cost_a, cost_b) -> np.ndarray:
    """Mask of the points no other point beats in both costs (both minimised)."""
    a, b = np.asarray(cost_a, float), np.asarray(cost_b, float)
    le = (a[None, :] <= a[:, None]) & (b[None, :] <= b[:, None])  # [i, j]: j is no worse than i in both
    lt = (a[None, :] < a[:, None]) | (b[None, :] < b[:, None])  # [i, j]: j is better than i in one
    return ~np.any(le & lt, axis=1)


def best_point(rows: list[dict]) -> int | None:
    """Index of the point with the fewest broadcasts among those that converge (ties: smaller error)."""
    ok = [i for i, r in enumerate(rows) if r["converged"]]
    if not ok:
        return None
    return min(ok, key=lambda i: (rows[i]["broadcasts"], rows[i]["integral_estimation_error"]))


# ----------------------------------------------------------------------------- outputs (I/O only)


def write_csv(path: Path, rows: list[dict], keys_: list[str]) -> None:
    """``sweep.csv``: a column per swept key, then :data:`ROW_FIGURES`; booleans as true/false."""
    cols = list(keys_) + list(ROW_FIGURES)

    def fmt(v):
        return ("true" if v else "false") if isinstance(v, bool) else v

    with open(path, "w", newline="") as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(cols)
        w.writerows([fmt(r[c]) for c in cols] for r in rows)


def write_best(path: Path, point: Point) -> None:
    swept = ", ".join(f"{k} = {v!r}" for k, v in point.values.items())
    path.write_text(f"# best sweep point: fewest broadcasts among the converged ({swept})\n"
                    + tomli_w.dumps(point.scn.to_dict()))


def plot_pareto(path: Path, rows: list[dict], keys_: list[str], *, error_key: str, title: str, helper=None) -> None:
    """``pareto.png``: broadcast ratio against error, the Pareto front marked (:func:`etswarm.plots.pareto`).

    ``helper``: a :class:`etswarm.runfolder.PlotHelper` started with the sweep (its matplotlib import
    overlaps the runs) draws it; if it does not deliver, it is drawn here.
    """
    x = [r["broadcast_ratio"] for r in rows]
    front = pareto_front(x, [r[error_key] for r in rows]).tolist()
    args = {"path": str(path), "rows": rows, "keys": list(keys_), "error_key": error_key, "title": title,
            "front": front}
    path = Path(path)
    path.unlink(missing_ok=True)
    if helper is not None and helper.send({"pareto": args}):
        helper.wait()
        if path.exists():
            return
    from etswarm import plots

    plots.pareto(path, rows, list(keys_), error_key=error_key, title=title, front=front)
