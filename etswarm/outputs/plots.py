"""The figures of a run (the thesis's figs. 3.3-3.6, broadcasts, losses, latency), of an ensemble and of a sweep.

Every function takes plain arrays (a run's ``timeseries.npz`` as a dict and its
summary) and writes one figure, as PNG and in any other format
asked for (``--format png,pdf``). Math is mathtext, legends sit outside
the data, units are on every axis. I/O only: nothing here computes a figure
the run folder does not hold.
"""

from __future__ import annotations

import logging
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

logger = logging.getLogger(__name__)

DPI = 150
_formats = ["png"]  # what this drawing writes (set_formats)

EST = r"$\|x - {}^i\hat{x}\|$"
CENTROID = r"$\|\sigma_{1d} - J_1 x\|$"
FORMATION = r"$\|\sigma_{2d} - J_2 x\|$"


def set_formats(formats) -> None:
    """The formats every figure is written in from now on (PNG always among them; any matplotlib writes)."""
    _formats[:] = ["png"] + [f for f in formats if f != "png"]


def _colours(n):
    cmap = plt.get_cmap("tab10" if n <= 10 else "viridis")
    return [cmap(i if n <= 10 else i / max(n - 1, 1)) for i in range(n)]


def _title(summary, what):
    return f"{what} — {summary.get('name', '')}: trigger {summary.get('trigger')}, tasks {summary.get('tasks')}"


def _legend(ax, n=0, **kw):
    """A legend beside the axes (it covers no data); none for a crowd of entries."""
    if n <= 14 and ax.get_legend_handles_labels()[0]:
        ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0, fontsize=8,
                  ncol=2 if n > 8 else 1, **kw)


FAULT_COLOURS = {"cut": "gold", "partition": "plum", "crash": "salmon"}  # (no line colour of tab10)


def _faults(ax, summary, label=True):
    """Shade the fault intervals of a run (SPEC §7) on a time axis."""
    net = summary.get("network") or {}
    shown = set()
    for f in net.get("faults", []):
        text = f"{f['kind']} {f['what']}"
        ax.axvspan(f["start_s"], f["end_s"], color=FAULT_COLOURS.get(f["kind"], "0.5"), alpha=0.12,
                   label=text if label and text not in shown else None)
        shown.add(text)


def _save(fig, path):
    path = Path(path)
    for fmt in _formats:
        fig.savefig(path.with_suffix("." + fmt), dpi=DPI, bbox_inches="tight")
    plt.close(fig)
    return path


def _tasks(summary):
    """Which tracking errors are controlled: (centroid, formation)."""
    tasks = summary.get("tasks", "both")
    return tasks in ("both", "centroid"), tasks in ("both", "formation")


def estimation_errors(ts, summary, path):
    """Thesis fig. 3.3: ``||x - ^i x̂||`` per robot, linear and log scale."""
    t, e = ts["t"], ts["estimation_error"]
    n = e.shape[1]
    fig, axes = plt.subplots(2, 1, figsize=(8.5, 6.5), sharex=True)
    for i, c in enumerate(_colours(n)):
        axes[0].plot(t, e[:, i], color=c, lw=1, label=f"robot {i + 1}")
        axes[1].semilogy(t, np.maximum(e[:, i], 1e-16), color=c, lw=1)
    axes[0].set_ylabel(f"estimation error {EST} [m]")
    axes[1].set_ylabel("estimation error [m] (log)")
    axes[1].set_xlabel("time [s]")
    axes[0].set_title(_title(summary, "Estimation errors"), fontsize=10)
    for k, ax in enumerate(axes):
        _faults(ax, summary, label=k == 0)
        ax.grid(True, alpha=0.3)
    _legend(axes[0], n)
    return _save(fig, path)


def tracking_errors(ts, summary, path):
    """Thesis fig. 3.4: centroid and formation tracking errors; a task that is off is drawn as not controlled."""
    t = ts["t"]
    c_on, f_on = _tasks(summary)
    fig, ax = plt.subplots(figsize=(8.5, 4.5))
    for on, series, name, colour in ((c_on, ts["centroid_error"], f"centroid {CENTROID}", "tab:blue"),
                                     (f_on, ts["formation_error"], f"formation {FORMATION}", "tab:green")):
        if on:
            ax.plot(t, series, lw=1.3, color=colour, label=name)
        else:
            ax.plot(t, series, lw=1.0, color="0.6", ls="--", label=f"{name} (not controlled)")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("tracking error [m]")
    ax.set_title(_title(summary, "Tracking errors"), fontsize=10)
    _faults(ax, summary)
    ax.grid(True, alpha=0.3)
    _legend(ax, 4)
    return _save(fig, path)


def messages_lost(ts, summary, path, window_s=0.1):
    """Messages that did not get through (lost, cut, or sent to a crashed agent) per second."""
    t, missed = ts["t"], ts["missed_messages"]
    dt = float(t[1] - t[0]) if t.size > 1 else 1.0
    w = max(1, int(round(window_s / dt)))
    rate = np.zeros_like(t, dtype=float)
    rate[w:] = (missed[w:] - missed[:-w]) / (w * dt)
    fig, ax = plt.subplots(figsize=(8.5, 4))
    ax.plot(t, rate, lw=1, color="tab:red", label=f"lost, cut or dropped\n(over {window_s:g} s)")
    _faults(ax, summary)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("messages lost [1/s]")
    ax.set_title(_title(summary, "Messages lost"), fontsize=10)
    ax.grid(True, alpha=0.3)
    _legend(ax, 4)
    return _save(fig, path)


def time_update(ts, summary, path, detail_s=(1.0, 1.05)):
    """Thesis figs. 3.5/3.15: time of each robot's latest broadcast against time, whole run and a detail."""
    t, lu = ts["t"], ts["last_update"]
    n = lu.shape[1]
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.5))
    lo, hi = detail_s
    if t.size and t[-1] < hi:
        lo, hi = 0.0, min(float(t[-1]), 0.05)
    sel = (t >= lo) & (t <= hi)
    for i, c in enumerate(_colours(n)):
        axes[0].step(t, lu[:, i], where="post", color=c, lw=1, label=f"robot {i + 1}")
        axes[1].step(t[sel], lu[sel, i], where="post", color=c, lw=1, marker=".", ms=3)
    for ax in axes:
        ax.set_xlabel("time [s]")
        ax.set_ylabel("time of latest broadcast [s]")
        ax.grid(True, alpha=0.3)
    axes[0].set_title(_title(summary, "Time update"), fontsize=9)
    axes[1].set_title(f"detail {lo:g}–{hi:g} s", fontsize=9)
    _legend(axes[1], n)
    return _save(fig, path)


def paths(ts, summary, path, instants=4):
    """Thesis fig. 3.6: the paths travelled, the desired centroid path (when that task is on) and the team at a
    few instants, joined as the desired formation's polygon (in the order ``formation_shape`` lists them). A
    3-D run is drawn in 3-D with its x-y and x-z projections."""
    x = ts["x"]
    if x.shape[2] == 3:
        return _paths_3d(ts, summary, path, instants)
    n = x.shape[1]
    cols = _colours(n)
    c_on, f_on = _tasks(summary)
    order = np.arange(n)  # the formation's polygon: its vertices in the order formation_shape lists them
    fig, ax = plt.subplots(figsize=(8.5, 7))
    for i, c in enumerate(cols):
        ax.plot(x[:, i, 0], x[:, i, 1], color=c, lw=1, label=f"robot {i + 1}")
    if c_on and "desired_centroid" in ts:
        dc = ts["desired_centroid"]
        ax.plot(dc[:, 0], dc[:, 1], "k--", lw=1, label="desired centroid")
    ax.plot(x[:, :, 0].mean(axis=1), x[:, :, 1].mean(axis=1), color="tab:brown", lw=0.9, ls=":", label="centroid")
    ks = np.linspace(0, x.shape[0] - 1, instants).astype(int) if x.shape[0] else []
    span = np.ptp(x[:, :, :2].reshape(-1, 2), axis=0).max() if x.size else 1.0
    for s, k in enumerate(ks):
        poly = x[k, np.r_[order, order[:1]], :2]
        ax.plot(poly[:, 0], poly[:, 1], color="tab:purple", lw=0.9, alpha=0.8,
                label="the team as the formation's polygon" if s == 0 else None)
        for i, c in enumerate(cols):
            ax.plot(x[k, i, 0], x[k, i, 1], "s", color=c, ms=4)
        if "t" in ts:
            top = x[k, :, :2][np.argmax(x[k, :, 1])]
            ax.annotate(f"t = {ts['t'][k]:.1f} s", top, xytext=(0, 6 + 10 * (s % 2)), textcoords="offset points",
                        ha="center", fontsize=8, color="0.15",
                        bbox={"boxstyle": "round,pad=0.15", "fc": "white", "ec": "0.8", "alpha": 0.85})
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.margins(0.05 + 0.02 * (span == 0))
    ax.set_title(_title(summary, "Paths"), fontsize=9)
    ax.grid(True, alpha=0.3)
    _legend(ax, n + 3)
    return _save(fig, path)


def _paths_3d(ts, summary, path, instants):
    x = ts["x"]
    n = x.shape[1]
    cols = _colours(n)
    c_on, _ = _tasks(summary)
    order = np.arange(n)  # (as in paths)
    fig = plt.figure(figsize=(15, 5.8))
    grid = fig.add_gridspec(1, 3, width_ratios=[1.25, 1, 1], wspace=0.45)
    ax3 = fig.add_subplot(grid[0], projection="3d")
    axy, axz = fig.add_subplot(grid[1]), fig.add_subplot(grid[2])
    ks = np.linspace(0, x.shape[0] - 1, instants).astype(int) if x.shape[0] else []
    for i, c in enumerate(cols):
        ax3.plot(x[:, i, 0], x[:, i, 1], x[:, i, 2], color=c, lw=1, label=f"robot {i + 1}")
        axy.plot(x[:, i, 0], x[:, i, 1], color=c, lw=1)
        axz.plot(x[:, i, 0], x[:, i, 2], color=c, lw=1)
    if c_on and "desired_centroid" in ts:
        dc = ts["desired_centroid"]
        ax3.plot(dc[:, 0], dc[:, 1], dc[:, 2], "k--", lw=1, label="desired centroid")
        axy.plot(dc[:, 0], dc[:, 1], "k--", lw=1)
        axz.plot(dc[:, 0], dc[:, 2], "k--", lw=1)
    for s, k in enumerate(ks):
        poly = x[k, np.r_[order, order[:1]], :]
        ax3.plot(poly[:, 0], poly[:, 1], poly[:, 2], color="tab:purple", lw=0.9,
                 label="the team as the formation's polygon" if s == 0 else None)
        axy.plot(poly[:, 0], poly[:, 1], color="tab:purple", lw=0.9)
        axz.plot(poly[:, 0], poly[:, 2], color="tab:purple", lw=0.9)
    ax3.set_xlabel("x [m]")
    ax3.set_ylabel("y [m]")
    ax3.set_zlabel("z [m]")
    axy.set_xlabel("x [m]")
    axy.set_ylabel("y [m]")
    axz.set_xlabel("x [m]")
    axz.set_ylabel("z [m]")
    axy.set_title("x–y", fontsize=9)
    axz.set_title("x–z", fontsize=9)
    for ax in (axy, axz):
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(True, alpha=0.3)
    ax3.zaxis.labelpad = 2
    fig.suptitle(_title(summary, "Paths (3-D, with the x–y and x–z projections)"), fontsize=10)
    handles, labels = ax3.get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=min(len(labels), 7), fontsize=8, frameon=False,
               bbox_to_anchor=(0.5, -0.04))  # below the panels: it covers none of them
    return _save(fig, path)


LINESTYLES = ("-", "--", "-.", ":")


def broadcasts(ts, summary, path):
    """Cumulative broadcasts per robot against time (each its own line style: the curves often coincide)."""
    t, fired = ts["t"], ts["fired"]
    n = fired.shape[1]
    fig, ax = plt.subplots(figsize=(8.5, 4.5))
    cum = np.cumsum(fired, axis=0)
    for i, c in enumerate(_colours(n)):
        ax.plot(t, cum[:, i], color=c, lw=1.3, ls=LINESTYLES[i % len(LINESTYLES)],
                label=f"robot {i + 1} ({int(cum[-1, i]) if cum.size else 0})")
    ax.plot(t, np.arange(1, t.size + 1), color="0.5", lw=0.8, ls=":", label="every step")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("broadcasts so far [messages]")
    ax.set_title(_title(summary, "Cumulative broadcasts"), fontsize=10)
    _faults(ax, summary)
    ax.grid(True, alpha=0.3)
    _legend(ax, n + 3)
    return _save(fig, path)


def latency(ts, summary, path):
    """Histogram of the one-way transport latency of estimate messages, per link (realtime runs), all of it."""
    lat, link = ts["latency_ms"], ts["latency_link"]
    fig, ax = plt.subplots(figsize=(8.5, 4.5))
    pairs = sorted({(int(j), int(i)) for j, i in link}, key=lambda p: (p[1], p[0]))
    if lat.size:
        hi = max(float(lat.max()), 1e-3)
        bins = np.linspace(0.0, hi * 1.02, 80)
        many = len(pairs) > 8
        if many:
            ax.hist(lat, bins=bins, color="tab:blue", alpha=0.8, label="every link")
        else:
            for (j, i), c in zip(pairs, _colours(len(pairs))):
                sel = (link[:, 0] == j) & (link[:, 1] == i)
                ax.hist(lat[sel], bins=bins, histtype="step", color=c, lw=1.2, label=f"{j}→{i}")
        med = float(np.median(lat))
        ax.axvline(med, color="k", ls=":", lw=1, label=f"median {med:.3f} ms")
        ax.axvline(float(lat.max()), color="tab:red", ls=":", lw=1, label=f"max {float(lat.max()):.3f} ms")
        ax.set_yscale("log")
        _legend(ax, (1 if many else len(pairs)) + 2)
    ax.set_xlabel("one-way latency of an estimate message [ms]")
    ax.set_ylabel("messages (log)")
    ax.set_title(_title(summary, "Transport latency"), fontsize=10)
    ax.grid(True, alpha=0.3)
    return _save(fig, path)


FIGURES = {
    "estimation_errors.png": estimation_errors,
    "tracking_errors.png": tracking_errors,
    "time_update.png": time_update,
    "paths.png": paths,
    "broadcasts.png": broadcasts,
}


def _threshold_curve(settings, t):
    """The detection threshold [m] at times ``t`` from ``summary.json``'s ``detection.settings``."""
    thr = settings["threshold"]
    if "constant_m" in thr:
        return np.full_like(t, thr["constant_m"], dtype=float)
    return thr["floor_m"] + (thr["initial_m"] - thr["floor_m"]) * np.exp(-thr["decay_per_s"] * t)


def residuals(ts, summary, path):
    """Fault detection (etswarm.maths.detection): per agent, each robot's residual ``‖ⁱr_k‖`` against the threshold,
    the actuator faults shaded and the first step each agent isolated the faulty robot marked."""
    t, r = ts["t"], ts["residual"]
    n = r.shape[1]
    det, dt = summary["detection"], summary.get("dt", float(t[1] - t[0]) if len(t) > 1 else 1.0)
    cols = 2 if n > 1 else 1
    rows = (n + cols - 1) // cols
    fig, axes = plt.subplots(rows, cols, figsize=(11, 2.3 * rows + 1.0), sharex=True, sharey=True, squeeze=False)
    thr = _threshold_curve(det["settings"], t)
    colours = _colours(n)
    faults = summary.get("actuator_faults", [])
    for m in range(rows * cols):
        ax = axes[m // cols, m % cols]
        if m >= n:
            ax.set_visible(False)
            continue
        for k, c in enumerate(colours):
            ax.semilogy(t, np.maximum(r[:, m, k], 1e-9), color=c, lw=0.9, label=f"robot {k + 1}")
        ax.semilogy(t, thr, color="k", lw=1.0, ls="--", label="threshold")
        for f in faults:
            ax.axvspan(f["start_step"] * dt, min(f["end_step"], len(t) - 1) * dt, color="salmon", alpha=0.15,
                       label=f"robot {f['robot']}: {f['what']}" if m == 0 else None)
        for f in det.get("faults", []):
            d = f["delay_s"].get(str(m + 1))
            if d is not None:
                ax.axvline(f["start_step"] * dt + d, color="tab:red", lw=0.8, ls=":",
                           label="isolated" if m == 0 else None)
        ax.set_title(f"agent {m + 1}: ‖$^{{{m + 1}}}r_k$‖", fontsize=9)
        ax.grid(True, alpha=0.3)
        if m % cols == 0:
            ax.set_ylabel("residual [m] (log)")
        if m // cols == rows - 1 or m + cols >= n:
            ax.set_xlabel("time [s]")
        ax.set_ylim(bottom=1e-6)
    fig.suptitle(_title(summary, "Fault detection residuals"), fontsize=10)
    handles, labels = axes[0, 0].get_legend_handles_labels()  # (the fault and isolation labels are agent 1's)
    if len(labels) <= 16:
        axes[0, cols - 1].legend(handles, labels, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0,
                                 fontsize=8)
    return _save(fig, path)


HELPER_SHARE = ("time_update.png", "paths.png", "latency.png")  # what a helper process draws (about half)


def figures(ts: dict) -> dict:
    """The figures of a run with these time series: file name -> drawing function."""
    figs = dict(FIGURES)
    if "missed_messages" in ts:
        figs["messages_lost.png"] = messages_lost
    if "latency_ms" in ts:
        figs["latency.png"] = latency
    if "residual" in ts:
        figs["residuals.png"] = residuals
    return figs


def draw_all(ts: dict, summary: dict, out_dir: str | Path, *, helper=None, formats=("png",)) -> list[Path]:
    """Draw every figure of a run into ``out_dir`` in ``formats``; returns the written PNG paths.

    ``helper``: a :class:`etswarm.outputs.runfolder.PlotHelper` draws :data:`HELPER_SHARE` meanwhile, from its run
    folder (whose data must be written by now); a figure it did not draw is drawn here after all."""
    set_formats(formats)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    figs = figures(ts)
    away = [name for name in figs if name in HELPER_SHARE] if helper is not None else []
    if away:
        for name in away:
            for fmt in _formats:
                (out / name).with_suffix("." + fmt).unlink(missing_ok=True)  # (an earlier drawing is not this one)
        if not helper.draw(out, away, formats=_formats):
            away = []
    written = {name: fn(ts, summary, out / name) for name, fn in figs.items() if name not in away}
    if away:
        helper.wait()
        for name in away:
            done = all((out / name).with_suffix("." + f).exists() for f in _formats)
            written[name] = out / name if done else figs[name](ts, summary, out / name)
    return [written[name] for name in figs]


# ----------------------------------------------------------------------------- an ensemble's figure


def ensemble(series: dict, t, summary, path, *, bands_of) -> Path:
    """An ensemble's errors over time: the mean over seeds with its 95 % band, per error, log scale."""
    c_on, f_on = _tasks(summary)
    panels = [("worst_estimation_error", r"worst estimation error $\max_i \|x - {}^i\hat{x}\|$ [m]", True),
              ("centroid_error", f"centroid error {CENTROID} [m]", c_on),
              ("formation_error", f"formation error {FORMATION} [m]", f_on)]
    fig, axes = plt.subplots(3, 1, figsize=(8.5, 8.5), sharex=True)
    n = len(summary.get("seeds", ()))
    for ax, (name, label, on) in zip(axes, panels):
        b = bands_of(series[name])
        colour = "tab:blue" if on else "0.6"
        ax.semilogy(t, np.maximum(b["mean"], 1e-16), color=colour, lw=1.2, ls="-" if on else "--",
                    label=f"mean of {n} seeds" + ("" if on else " (not controlled)"))
        ax.fill_between(t, np.maximum(b["lo"], 1e-16), np.maximum(b["hi"], 1e-16), color=colour, alpha=0.3,
                        label="95 % interval of the mean")
        ax.fill_between(t, np.maximum(b["min"], 1e-16), np.maximum(b["max"], 1e-16), color=colour, alpha=0.1,
                        lw=0, label="range of the seeds")
        _faults(ax, summary, label=name == "worst_estimation_error")
        ax.set_ylabel(label, fontsize=8)
        ax.grid(True, alpha=0.3)
    axes[-1].set_xlabel("time [s]")
    axes[0].set_title(_title(summary, f"Errors over {n} seeds"), fontsize=10)
    _legend(axes[0], 3)
    return _save(fig, path)


# ----------------------------------------------------------------------------- runs compared


COMPARED = (("estimation_errors.png", r"worst estimation error $\max_i \|x - {}^i\hat{x}\|$ [m]",
             "worst_estimation_error", None),
            ("centroid_errors.png", f"centroid error {CENTROID} [m]", "centroid_error", 0),
            ("formation_errors.png", f"formation error {FORMATION} [m]", "formation_error", 1))


def compare(runs: list[tuple[str, dict, dict]], out: Path, *, bands_of) -> list[Path]:
    """Overlay plots of runs' errors, one figure per error: a run as a line, an ensemble as its mean with the
    95 % band of the mean; a task a run does not control dashed; every run's fault intervals shaded."""
    written = []
    faults, whose = {}, {}
    for label, summary, _ in runs:  # the same fault in several runs is shaded once, naming the runs
        for f in (summary.get("network") or {}).get("faults", []):
            key = (f["kind"], f["what"], f["start_s"], f["end_s"])
            faults.setdefault(key, dict(f))
            whose.setdefault(key, []).append(label)
    for key, f in faults.items():
        f["what"] = f"{f['what']} ({', '.join(whose[key]) if len(whose[key]) < len(runs) else 'every run'})"
    shading = {"network": {"faults": list(faults.values())}}
    colours = _colours(len(runs))
    for name, ylabel, key, task in COMPARED:
        fig, ax = plt.subplots(figsize=(9.5, 4.8))
        for (label, summary, ts), colour in zip(runs, colours):
            on = True if task is None else _tasks(summary)[task]
            ls = "-" if on else "--"
            text = label + ("" if on else " (not controlled)")
            if summary.get("ensemble"):
                b = bands_of(ts[key])
                ax.semilogy(ts["t"], np.maximum(b["mean"], 1e-16), color=colour, lw=1.2, ls=ls,
                            label=f"{text}: mean")
                ax.fill_between(ts["t"], np.maximum(b["lo"], 1e-16), np.maximum(b["hi"], 1e-16), color=colour,
                                alpha=0.25, lw=0)
            else:
                series = ts["estimation_error"].max(axis=1) if key == "worst_estimation_error" else ts[key]
                ax.semilogy(ts["t"], np.maximum(series, 1e-16), color=colour, lw=1.1, ls=ls, label=text)
        _faults(ax, shading)
        ax.set_xlabel("time [s]")
        ax.set_ylabel(ylabel)
        bands = any(s.get("ensemble") for _, s, _ in runs)
        ax.set_title(f"{len(runs)} runs compared" + (" (shaded: 95 % interval of an ensemble's mean)" if bands else ""),
                     fontsize=10)
        ax.grid(True, alpha=0.3)
        _legend(ax, len(runs) + len(faults))
        written.append(_save(fig, out / name))
    return written


# ----------------------------------------------------------------------------- a sweep's figure


def pareto(path, rows: list[dict], keys: list[str], *, error_key: str, title: str, front, best=None) -> Path:
    """A sweep's broadcast ratio against its error: converged points, the Pareto front among them (mask
    ``front``) marked and labelled, the points that did not converge as crosses, never on the front, and the
    chosen ``best`` row. Points whose error is not finite (a diverged run) are on no axis: left out."""
    x = np.array([np.nan if r.get("broadcast_ratio") is None else r["broadcast_ratio"] for r in rows], dtype=float)
    y = np.array([np.nan if r.get(error_key) is None else r[error_key] for r in rows], dtype=float)
    conv = np.array([bool(r.get("converged")) for r in rows])
    front = np.asarray(front, dtype=bool) & conv
    shown = np.isfinite(x) & np.isfinite(y)
    ylog = bool(shown.any() and np.all(y[shown] > 0))
    fig, ax = plt.subplots(figsize=(9.5, 6.0))
    ax.scatter(x[~conv & shown], y[~conv & shown], s=34, marker="x", color="0.35", lw=1.2,
               label="not converged (never on the front)", zorder=4)
    ax.scatter(x[conv & shown], y[conv & shown], s=16, color="tab:blue", alpha=0.6, label="converged", zorder=2)
    on = front & shown
    order = np.argsort(x[on], kind="stable")
    ax.plot(x[on][order], y[on][order], "-o", color="tab:red", mfc="none", ms=8, lw=1.2,
            label="Pareto front of the converged", zorder=3)
    idx = np.flatnonzero(on)[order]
    for n_label, i in enumerate(idx[:: max(1, len(idx) // 12)]):
        label = ", ".join(f"{k.split('.')[-1]}={_short(rows[i][k])}" for k in keys)
        # neighbours along the front alternate above and below it: their labels never sit on each other
        above = n_label % 2 == 0
        ax.annotate(label, (x[i], y[i]), xytext=(6, 9 if above else -13), textcoords="offset points", fontsize=7,
                    color="tab:red", bbox={"boxstyle": "round,pad=0.1", "fc": "white", "ec": "none", "alpha": 0.8})
    if best is not None and shown[best]:
        ax.scatter([x[best]], [y[best]], s=160, marker="*", color="gold", edgecolor="k", zorder=5,
                   label="best.toml (fewest broadcasts within the budget)")
    if ylog:
        ax.set_yscale("log")
    ylabel = {"integral_estimation_error": r"$\int \max_i \|x - {}^i\hat{x}\|\,dt$ [m·s]",
              "final_estimation_error": r"final $\max_i \|x - {}^i\hat{x}\|$ [m]",
              "max_estimation_error": r"$\max_{t,i} \|x - {}^i\hat{x}\|$ [m]"}.get(error_key, f"{error_key} [m]")
    ax.set_xlabel("broadcast ratio [broadcasts / (robots × steps)]")
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=10)
    ax.grid(True, alpha=0.3)
    _legend(ax, 5)
    return _save(fig, path)


def _short(v):
    return f"{v:.3g}" if isinstance(v, float) else str(v)
