"""Run folders: what every run leaves on disk (docs/reference/run-folder.md).

::

    RUN/config.toml      the resolved scenario
    RUN/summary.json     headline figures
    RUN/timeseries.npz   per-step records
    RUN/events.csv       one row per broadcast
    RUN/plots/*.png      the thesis's figures for this run

Only I/O lives here; the figures and arrays come from :mod:`etswarm.engine.summary`.
"""

from __future__ import annotations

import csv
import datetime as _dt
import json
import logging
import os
import time
from pathlib import Path

import numpy as np
import tomli_w

from etswarm.engine.summary import TIMESERIES_KEYS, summarize, timeseries
from etswarm.outputs import provenance
from etswarm.errors import RunFolderError

PENDING = ".pending"  # in a folder while a detached process still writes some of its files
LOG = "outputs.log"  # what failed in that process (only when something did)


def mark_pending(folder, **what) -> Path:
    """Write ``folder``'s :data:`PENDING` marker (when, and ``what`` the detached process writes); its path."""
    marker = Path(folder) / PENDING
    marker.write_text(json.dumps({"started": time.time(), **what}) + "\n")
    return marker

logger = logging.getLogger(__name__)

RESULT_FILES = ("summary.json", "timeseries.npz", "sweep.csv", "ensemble.csv", "channel.csv")
#: What a run folder holds (the docs' reference table).
FILES = {
    "config.toml": "the resolved scenario: every key as the run used it, loadable again",
    "summary.json": "the headline figures: broadcasts per robot and their ratio, final and largest errors, λ_M and μ, "
                    "inter-event times, time to converge, `converged`, `complete`, the network's accounting, "
                    "detection, `provenance` (version, commit, command line, config hash, date, host, packages)",
    "timeseries.npz": "the per-step arrays (below)",
    "events.csv": "one row per broadcast: `step,t,robot,delta_norm,threshold` (robots 1..N, floats exact)",
    "plots/*.png": "the thesis's figures 3.3-3.6 and the broadcasts (and `.pdf`/`.svg` with `--format`)",
    "recording.rrd": "the rerun recording (`rerun recording.rrd` opens it)",
    "ensemble.csv": "(an ensemble folder) one row of figures per seed",
    "sweep.csv, sweep_seeds.csv, best.toml, pareto.png": "(a sweep folder) a row per point, per point and seed, "
                                                          "the best point's scenario, the trade-off",
}


def fresh_out(out) -> Path:
    """``--out`` for a new run: a folder that holds no earlier result (runs never mix: refused, not merged)."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise RunFolderError(f"--out {out}: a file, not a folder")
    held = [name for name in RESULT_FILES if (out / name).exists()]
    if held:
        raise RunFolderError(f"--out {out} holds an earlier result ({held[0]}): give another folder or remove it")
    return out


def new_run_dir(base: str | Path, name: str) -> Path:
    """A fresh folder ``base/<name>-<YYYYmmdd-HHMMSS>[-n]`` (created)."""
    stamp = _dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    base = Path(base)
    for n in range(1000):
        path = base / (f"{name}-{stamp}" + (f"-{n}" if n else ""))
        try:
            path.mkdir(parents=True, exist_ok=False)
            return path
        except FileExistsError:
            continue
    raise RunFolderError(f"cannot create a run folder under {base}")


def write_events(path: Path, res) -> None:
    """``events.csv``: ``step,t,robot,delta_norm,threshold``, robots 1..N, floats exact (repr).

    Written a chunk of rows at a time, each value's text made once: a step's ``step,t,`` once for all its
    rows and each distinct threshold once (the estimation-error trigger's is the same for every robot at a
    step), since ``repr`` of a float is most of the cost (a big team broadcasts millions of times)."""
    n = res.steps_done
    steps, robots = np.nonzero(res.fired[:n])
    head = [f"{k},{t!r}," for k, t in enumerate(res.t[:n].tolist())]
    names = [f"{r}," for r in range(1, res.fired.shape[1] + 1)]
    with open(path, "w", newline="") as f:
        f.write("step,t,robot,delta_norm,threshold\n")
        for a in range(0, len(steps), EVENTS_CHUNK):
            k, r = steps[a:a + EVENTS_CHUNK], robots[a:a + EVENTS_CHUNK]
            level, at = np.unique(res.threshold[k, r], return_inverse=True)
            level = [f",{v!r}\n" for v in level.tolist()]
            f.write("".join([head[i] + names[j] + repr(d) + level[q] for i, j, d, q in
                             zip(k.tolist(), r.tolist(), res.delta_norm[k, r].tolist(), at.ravel().tolist())]))


EVENTS_CHUNK = 1 << 16  # rows of events.csv made and written at a time (bounded memory for millions)
#: An array up to this size is compressed in ``timeseries.npz`` whatever it holds; above it, only if a sample
#: of its bytes compresses to :data:`NPZ_WORTH` of its size or less [bytes]. A run's states and estimates are
#: float noise to zlib (a big team's cost seconds and saved little: docs/benchmarks.md); its flags and stamps
#: compress to nothing.
NPZ_SMALL, NPZ_SAMPLE, NPZ_WORTH = 1 << 20, 1 << 18, 0.8


def write_npz(path: Path, arrays: dict) -> None:
    """``arrays`` as ``path`` in NumPy's ``.npz`` format (``np.load`` reads it), each array compressed only if
    that is worth it (:data:`NPZ_SMALL`, :data:`NPZ_WORTH`)."""
    import zipfile
    import zlib

    with zipfile.ZipFile(path, "w", allowZip64=True) as zf:
        for name, value in arrays.items():
            a = np.asanyarray(value)
            packed = a.nbytes <= NPZ_SMALL
            if not packed:
                sample = np.ascontiguousarray(a.reshape(-1)[:NPZ_SAMPLE // max(a.itemsize, 1)]).tobytes()
                packed = len(zlib.compress(sample, 1)) <= NPZ_WORTH * len(sample)
            info = zipfile.ZipInfo(name + ".npy", date_time=_dt.datetime.now().timetuple()[:6])
            info.compress_type = zipfile.ZIP_DEFLATED if packed else zipfile.ZIP_STORED
            info.external_attr = 0o644 << 16  # (rw-r--r-- when unzipped, as np.savez writes it)
            with zf.open(info, "w", force_zip64=True) as fh:
                np.lib.format.write_array(fh, a, allow_pickle=False)


def _atomic_json(path: Path, data: dict) -> None:
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(_finite(data), indent=2, allow_nan=False, default=_json_default) + "\n")
    os.replace(tmp, path)


def _finite(o):
    """``o`` with every float that is not finite (a diverged run's errors) as None: valid JSON, always."""
    if isinstance(o, float | np.floating):
        return float(o) if np.isfinite(o) else None
    if isinstance(o, dict):
        return {k: _finite(v) for k, v in o.items()}
    if isinstance(o, list | tuple):
        return [_finite(v) for v in o]
    if isinstance(o, np.ndarray):
        return _finite(o.tolist())
    return o


def _json_default(o):
    if isinstance(o, np.integer):
        return int(o)
    if isinstance(o, np.floating):
        return float(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(type(o))


class PlotHelper:
    """A second process (``python -m etswarm.outputs.plothelper FOLDER``) that draws figures while this one does
    other work: some of a run's figures (:data:`etswarm.outputs.plots.HELPER_SHARE`) while this process draws the
    others, or a sweep's figure while the sweep runs. matplotlib uses one core and its import is most of
    what a small figure costs, so the helper is started early and its imports overlap; it is told what to
    draw once the data is written, which it reads back. It prints nothing: a figure it did not draw (it
    failed, or was slow) is drawn by the caller after all."""

    TIMEOUT_S = 60.0

    def __init__(self, run_dir):
        import subprocess
        import sys

        from etswarm.runtime import stopping

        env = dict(os.environ)
        stopping.single_threaded_maths(env)
        self.proc = subprocess.Popen([sys.executable, "-m", "etswarm.outputs.plothelper", str(run_dir)],
                                     stdin=subprocess.PIPE, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
        self.detached = False

    @staticmethod
    def start(run_dir, *, spare_core: bool = True) -> PlotHelper | None:
        """A helper for the run folder ``run_dir`` if this machine has a core to spare for it (else None: it
        would only slow the drawing); with ``spare_core`` False whatever the cores (a job nobody waits for,
        :meth:`detach`). None too if no process can start."""
        try:
            cores = len(os.sched_getaffinity(0))
        except AttributeError:  # pragma: no cover - not Linux
            cores = os.cpu_count() or 1
        if spare_core and cores < 2:
            return None
        try:
            return PlotHelper(run_dir)
        except OSError:  # pragma: no cover - cannot start a process: draw everything here
            return None

    def draw(self, out_dir, figures, formats=("png",)) -> bool:
        """Hand the helper a run's figures, to draw into ``out_dir`` in ``formats``; False if it cannot take them
        (the caller draws them)."""
        return self.send({"out": str(out_dir), "figures": list(figures), "formats": list(formats)})

    def send(self, job: dict) -> bool:
        """Hand the helper its one job (:mod:`etswarm.outputs.plothelper`); False if it cannot take it."""
        try:
            self.proc.stdin.write((json.dumps(job) + "\n").encode())
            self.proc.stdin.close()
            return True
        except OSError:
            self.close()
            return False

    def wait(self) -> None:
        import subprocess

        try:
            self.proc.wait(self.TIMEOUT_S)
        except subprocess.TimeoutExpired:
            self.close()

    def detach(self) -> None:
        """Let the helper finish its job after this process is gone: :meth:`close` leaves it running."""
        self.detached = True

    def close(self) -> None:
        """Stop the helper if it is still there (never leave it behind), unless it was :meth:`detach`-ed."""
        if self.proc.poll() is None and not self.detached:
            try:
                self.proc.stdin.close()
            except OSError:
                pass
            self.proc.kill()
            self.proc.wait()


def write(res, out_dir: str | Path, *, extra_summary: dict | None = None, plots: bool = True,
          extra_series: dict | None = None, on_data=None, formats=("png",)) -> dict:
    """Write a complete run folder for ``res``; returns the summary.

    ``extra_series``: more arrays for ``timeseries.npz`` (a realtime run's latency samples);
    ``on_data(out_dir)`` is called once the data is written, before the plots are drawn.

    Data first (config, time series, events, summary), plots last, so a run
    interrupted while drawing still leaves a readable folder. The plots are
    drawn by this process and a :class:`PlotHelper`.
    """
    helper = PlotHelper.start(out_dir) if plots else None
    try:
        return _write(res, Path(out_dir), extra_summary, plots, extra_series, helper, on_data, formats)
    finally:
        if helper is not None:
            helper.close()


def _write(res, out: Path, extra_summary, plots, extra_series, helper, on_data, formats) -> dict:
    out.mkdir(parents=True, exist_ok=True)
    resolved = tomli_w.dumps(res.scenario.to_dict())
    (out / "config.toml").write_text(f"# resolved scenario (from {res.scenario.source})\n" + resolved)
    ts = {**timeseries(res), **(extra_series or {})}
    write_npz(out / "timeseries.npz", ts)
    write_events(out / "events.csv", res)
    summary = summarize(res, extra=extra_summary)
    summary["provenance"] = provenance.collect(resolved)
    _atomic_json(out / "summary.json", summary)
    if on_data is not None:
        on_data(out)
    if plots:
        from etswarm.outputs import plots as plotting

        plotting.draw_all(ts, summary, out / "plots", helper=helper, formats=formats)
    return summary


ENSEMBLE_KEYS = ("t", "seeds", "worst_estimation_error", "centroid_error", "formation_error")


def write_ensemble(ens, out_dir: str | Path, *, plots: bool = True, formats=("png",)) -> dict:
    """An ensemble folder (``etswarm simulate --seeds K``): ``ensemble.csv`` (a row per seed), ``summary.json``
    (each figure's mean, std and 95 % interval; provenance), ``timeseries.npz`` (the errors over time, a row
    per seed), ``config.toml`` and ``plots/ensemble_errors.png``; returns the summary."""
    import csv

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    scn = ens.base
    resolved = tomli_w.dumps(scn.to_dict())
    (out / "config.toml").write_text(f"# resolved scenario (from {scn.source}); run over seeds "
                                     f"{ens.seeds[0]}..{ens.seeds[-1]}, shown with the first\n" + resolved)
    t = scn.times()[:ens.series["centroid_error"].shape[1]]
    write_npz(out / "timeseries.npz", {"t": t, "seeds": np.asarray(ens.seeds, dtype=np.int64), **ens.series})
    cols = list(ens.rows[0])
    with open(out / "ensemble.csv", "w", newline="") as fh:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(cols)
        for r in ens.rows:
            w.writerow([("true" if r[c] else "false") if isinstance(r[c], bool) else ("" if r[c] is None else r[c])
                        for c in cols])
    summary = ens.summary()
    summary["provenance"] = provenance.collect(resolved)
    _atomic_json(out / "summary.json", summary)
    if plots and t.size > 1:
        draw_ensemble(out, formats=formats)
    return summary


def draw_ensemble(run_dir, *, formats=("png",)) -> Path:
    """Draw an ensemble folder's figure from its written data."""
    from etswarm.outputs import plots as plotting
    from etswarm.maths import stats

    summary, ts = load(run_dir)
    plotting.set_formats(formats)
    (Path(run_dir) / "plots").mkdir(exist_ok=True)
    return plotting.ensemble(ts, ts["t"], summary, Path(run_dir) / "plots" / "ensemble_errors.png",
                             bands_of=stats.bands)


def ensemble_headline(run_dir, summary: dict) -> str:
    """The last line of an ensemble: its folder and the mean and 95 % interval of the headline figures."""
    figs = summary["figures"]
    n, planned = len(summary["seeds"]), summary.get("seeds_planned", len(summary["seeds"]))
    state = "" if summary.get("complete", True) else f" [INCOMPLETE: {n} of {planned} seeds]"

    def iv(name, fmt):
        f = figs.get(name) or {}
        if f.get("mean") is None:
            return "-"
        text = format(f["mean"], fmt)
        return text + (f" [{format(f['ci95'][0], fmt)}, {format(f['ci95'][1], fmt)}]" if f.get("ci95") else "")

    return (f"ensemble folder: {run_dir}{state} | {n} seeds, {summary['converged_seeds']} converged | mean "
            f"[95 % interval]: broadcasts {iv('broadcasts', '.0f')}, final errors [m] estimation "
            f"{iv('final_estimation_error', '.3g')}, centroid {iv('final_centroid_error', '.3g')}, formation "
            f"{iv('final_formation_error', '.3g')}")


def headline(run_dir, summary: dict) -> str:
    """The last line of a run: where its folder is and its headline figures (``-`` for a run that never
    stepped, e.g. one interrupted during start-up)."""
    f = summary.get("final") or {}
    est = max(f["estimation_error"]) if f.get("estimation_error") else None
    state = "" if summary.get("complete", True) else " [INCOMPLETE]"
    if summary.get("diverged"):
        state = f" [DIVERGED at step {summary['diverged']['step']}]"
    ratio = summary.get("broadcast_ratio")
    share = f"{100 * ratio:.1f} %" if ratio is not None else "-"
    tasks = summary.get("tasks", "both")
    off = {"centroid": tasks == "formation", "formation": tasks == "centroid"}  # a task this run does not control

    def task(name):
        v = _g(f.get(f"{name}_error"))
        return f"{name} {v} (not controlled)" if off[name] and v != "-" else f"{name} {v}"

    return (f"run folder: {run_dir}{state} | broadcasts {summary.get('broadcasts_total', '-')} "
            f"({share} of robot-steps) | final errors [m]: estimation {_g(est)}, {task('centroid')}, "
            f"{task('formation')}")


def _g(v) -> str:
    return "-" if v is None else f"{v:.3g}"


def update_summary(out_dir: str | Path, **fields) -> dict:
    """Add fields to an existing ``summary.json``."""
    path = Path(out_dir) / "summary.json"
    summary = json.loads(path.read_text())
    summary.update(fields)
    _atomic_json(path, summary)
    return summary


def load(run_dir: str | Path) -> tuple[dict, dict]:
    """``(summary, timeseries)`` of a run folder; :class:`RunFolderError` if it is not one."""
    run = Path(run_dir)
    if not run.is_dir():
        raise RunFolderError(f"not a run folder: {run} does not exist")
    try:
        summary = json.loads((run / "summary.json").read_text())
    except FileNotFoundError:
        raise RunFolderError(f"not a run folder: {run} has no summary.json") from None
    except (json.JSONDecodeError, OSError) as exc:
        raise RunFolderError(f"{run}/summary.json is unreadable: {exc}") from None
    try:
        with np.load(run / "timeseries.npz") as z:
            ts = {k: z[k] for k in z.files}
    except FileNotFoundError:
        raise RunFolderError(f"not a run folder: {run} has no timeseries.npz") from None
    except (OSError, ValueError) as exc:
        raise RunFolderError(f"{run}/timeseries.npz is unreadable: {exc}") from None
    missing = [k for k in (ENSEMBLE_KEYS if summary.get("ensemble") else TIMESERIES_KEYS) if k not in ts]
    if missing:
        raise RunFolderError(f"{run}/timeseries.npz lacks {', '.join(missing)}")
    return summary, ts
