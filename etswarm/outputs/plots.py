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
import numpy as np
from matplotlib.figure import Figure
from matplotlib.ticker import LogLocator

logger = logging.getLogger(__name__)

DPI = 150
PNG = {"compress_level": 1}  # zlib's fastest level: a third of the encoding time, files about 30 % larger
_formats = ["png"]  # what this drawing writes (set_formats)
# Figures are matplotlib.figure.Figure objects, never pyplot's: no backend is switched (a notebook keeps its own)
# and no global figure state is kept. Margins are fixed per figure: one drawing per file, where a tight or
# constrained layout draws twice.
MARGINS = {"left": 0.09, "right": 0.80, "bottom": 0.11, "top": 0.91}  # legend beside the axes, on the right
LINESTYLES = ("-", "--", "-.", ":")  # robots' curves often coincide: each its own style too

EST = r"$\|x - {}^i\hat{x}\|$"
CENTROID = r"$\|\sigma_{1d} - J_1 x\|$"
FORMATION = r"$\|\sigma_{2d} - J_2 x\|$"


def set_formats(formats) -> None:
    """The formats every figure is written in from now on (PNG always among them; any matplotlib writes)."""
    _formats[:] = ["png"] + [f for f in formats if f != "png"]


def _colours(n):
    cmap = matplotlib.colormaps["tab10" if n <= 10 else "viridis"]
    return [cmap(i if n <= 10 else i / max(n - 1, 1)) for i in range(n)]


def words(summary) -> str:
    """A run's trigger and tasks in words (``estimation-error trigger (2.69), centroid and formation``)."""
    from etswarm.engine.summary import describe

    return describe(summary.get("trigger"), summary.get("tasks"))


def _title(summary, what):
    return f"{what} — {summary.get('name', '')}: {words(summary)}"


def _figure(figsize, *, legend=True, **margins):
    """A new figure with fixed margins (room for a legend on the right unless ``legend`` is False)."""
    fig = Figure(figsize=figsize, dpi=DPI)
    m = {**MARGINS, **({} if legend else {"right": 0.97}), **margins}
    fig.subplots_adjust(**m)
    return fig


def _log(ax, axis="y"):
    """A log axis with its minor ticks at 2 and 5 only (the default's eight per decade cost time, add little)."""
    (ax.set_yscale if axis == "y" else ax.set_xscale)("log")
    getattr(ax, f"{axis}axis").set_minor_locator(LogLocator(subs=(2.0, 5.0)))


CROWD = 14  # more robots than this: no entry per robot in a legend, no polygon joining them all


def _robot_label(i, n):
    """Robot i's legend entry, or for a crowd one entry for all of them (on the first)."""
    if n <= CROWD:
        return f"robot {i + 1}"
    return f"robots 1..{n} (colour by number)" if i == 0 else None


def _legend(ax, n=0, **kw):
    """A legend beside the axes (it covers no data); none for a crowd of entries."""
    if n <= CROWD and ax.get_legend_handles_labels()[0]:
        ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0, fontsize=8,
                  ncol=2 if n > 8 else 1, **kw)


FAULT_COLOURS = {"cut": "gold", "partition": "plum", "crash": "salmon"}  # (no line colour of tab10)


def _faults(ax, summary, label=True):
    """Shade the fault intervals of a run (docs/guide/faults.md) on a time axis."""
    net = summary.get("network") or {}
    shown = set()
    for f in net.get("faults", []):
        text = f"{f['kind']} {f['what']}"
        ax.axvspan(f["start_s"], f["end_s"], color=FAULT_COLOURS.get(f["kind"], "0.5"), alpha=0.12,
                   label=text if label and text not in shown else None)
        shown.add(text)


def _save(fig, path):
    """Write ``fig`` to ``path`` in every format asked for; with ``path`` None, return the figure instead (the
    Python API: a notebook shows it)."""
    if path is None:
        return fig
    path = Path(path)
    for fmt in _formats:
        fig.savefig(path.with_suffix("." + fmt), dpi=DPI, format=fmt, **({"pil_kwargs": PNG} if fmt == "png" else {}))
    return path


def _tasks(summary):
    """Which tracking errors are controlled: (centroid, formation)."""
    tasks = summary.get("tasks", "both")
    return tasks in ("both", "centroid"), tasks in ("both", "formation")


def estimation_errors(ts, summary, path):
    """Thesis fig. 3.3: ``||x - ^i x̂||`` per robot, linear and log scale."""
    t, e = ts["t"], ts["estimation_error"]
    n = e.shape[1]
    fig = _figure((8.5, 6.5), bottom=0.08, top=0.94)
    axes = fig.subplots(2, 1, sharex=True)
    fig.subplots_adjust(hspace=0.08)
    for i, c in enumerate(_colours(n)):
        axes[0].plot(t, e[:, i], color=c, lw=1, label=f"robot {i + 1}")
        axes[1].plot(t, np.maximum(e[:, i], 1e-16), color=c, lw=1)
    _log(axes[1])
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
    fig = _figure((8.5, 4.5))
    ax = fig.subplots()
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
    fig = _figure((8.5, 4))
    ax = fig.subplots()
    ax.plot(t, rate, lw=1, color="tab:red", label=f"lost, cut or dropped\n(over {window_s:g} s)")
    _faults(ax, summary)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("messages lost [1/s]")
    ax.set_title(_title(summary, "Messages lost"), fontsize=10)
    ax.grid(True, alpha=0.3)
    _legend(ax, 4)
    return _save(fig, path)


def channel_load(ts, summary, path, window_s=0.1):
    """A shared medium over the run: the fraction of time it carried a frame, and the fraction of the frames
    that started which collided, each over a sliding window."""
    t = ts["t"]
    dt = float(t[1] - t[0]) if t.size > 1 else 1.0
    w = max(1, int(round(window_s / dt)))
    kernel = np.ones(w) / w
    busy = np.convolve(ts["channel_busy"], kernel, mode="same")
    frames = np.convolve(ts["channel_frames"].astype(float), np.ones(w), mode="same")
    lost = np.convolve(ts["channel_collided"].astype(float), np.ones(w), mode="same")
    coll = np.divide(lost, frames, out=np.full_like(frames, np.nan), where=frames > 0)
    ch = summary.get("channel", {})
    fig = _figure((8.5, 4))
    ax = fig.subplots()
    ax.plot(t, busy, lw=1.2, color="tab:blue", label="busy")
    ax.plot(t, coll, lw=1.0, color="tab:red", label="collided")
    _faults(ax, summary)
    ax.set_ylim(-0.02, 1.02)
    ax.set_xlabel("time [s]")
    ax.set_ylabel(f"fraction (over {window_s:g} s)")
    what = f"{ch.get('mac', '')}, {ch.get('bitrate_bps', 0) / 1e6:g} Mbit/s, a frame {1e3 * ch.get('frame_airtime_s', 0):.3g} ms"
    ax.set_title(f"The shared channel ({what})\n{summary.get('name', '')}: {words(summary)}", fontsize=10)
    ax.grid(True, alpha=0.3)
    _legend(ax, 2)
    return _save(fig, path)


def time_update(ts, summary, path, detail_s=(1.0, 1.05)):
    """Thesis figs. 3.5/3.15: when the robots broadcast. Left, over the whole run, each broadcast's inter-event
    time (the time since the same robot's previous broadcast: how old its neighbours' value of it had become);
    right, the thesis's staircase of the time of the latest broadcast over a short detail, every step marked."""
    t, lu, fired = ts["t"], ts["last_update"], ts["fired"]
    n = lu.shape[1]
    fig = _figure((12, 4.6), left=0.06, right=0.88, top=0.84, wspace=0.28)
    axes = fig.subplots(1, 2)
    lo, hi = detail_s
    if t.size and t[-1] < hi:
        lo, hi = 0.0, min(float(t[-1]), 0.05)
    sel = (t >= lo) & (t <= hi)
    gaps = False
    for i, c in enumerate(_colours(n)):
        tb = t[fired[:, i]]
        if tb.size > 1:
            gaps = True
            axes[0].plot(tb[1:], 1e3 * np.diff(tb), ls="none", marker=".", ms=2.5, color=c, label=f"robot {i + 1}")
        axes[1].step(t[sel], lu[sel, i], where="post", color=c, lw=1, marker=".", ms=3, label=f"robot {i + 1}")
    if gaps:
        _log(axes[0])
    axes[0].set_ylabel("time since its previous broadcast [ms]")
    axes[1].set_ylabel("time of its latest broadcast [s]")
    for ax in axes:
        ax.set_xlabel("time [s]")
        ax.grid(True, alpha=0.3)
    _faults(axes[0], summary, label=False)
    axes[0].set_title("inter-event times: one dot per broadcast, whole run", fontsize=9)
    axes[1].set_title(f"time of the latest broadcast, {lo:g}–{hi:g} s (thesis fig. 3.5)", fontsize=9)
    fig.suptitle(_title(summary, "When the robots broadcast"), fontsize=10)
    _legend(axes[1], n)
    return _save(fig, path)


def paths(ts, summary, path, instants=4):
    """Thesis fig. 3.6: the paths travelled, the desired centroid path (when that task is on) and the team at a
    few instants, joined as the desired formation's polygon (in the order ``formation_shape`` lists them), with
    each robot's heading there if it has one (``ts["heading"]``, a unicycle). A 3-D run is drawn in 3-D with its
    x-y and x-z projections."""
    x = ts["x"]
    if x.shape[2] == 3:
        return _paths_3d(ts, summary, path, instants)
    n = x.shape[1]
    cols = _colours(n)
    c_on, f_on = _tasks(summary)
    order = np.arange(n)  # the formation's polygon: its vertices in the order formation_shape lists them
    fig = _figure((9.5, 7), right=0.74, left=0.08, bottom=0.08, top=0.94)
    ax = fig.subplots()
    crowd = n > CROWD
    for i, c in enumerate(cols):
        ax.plot(x[:, i, 0], x[:, i, 1], color=c, lw=0.5 if crowd else 1, label=_robot_label(i, n))
    if c_on and "desired_centroid" in ts:
        dc = ts["desired_centroid"]
        ax.plot(dc[:, 0], dc[:, 1], "k--", lw=1, label="desired centroid")
    ax.plot(x[:, :, 0].mean(axis=1), x[:, :, 1].mean(axis=1), color="tab:brown", lw=0.9, ls=":", label="centroid")
    ks = np.linspace(0, x.shape[0] - 1, instants).astype(int) if x.shape[0] else []
    span = np.ptp(x[:, :, :2].reshape(-1, 2), axis=0).max() if x.size else 1.0
    for s, k in enumerate(ks):
        if crowd:  # (a polygon through hundreds of robots is a scribble: the team as points)
            ax.scatter(x[k, :, 0], x[k, :, 1], s=6, color="0.2", zorder=3,
                       label="the team at a few instants" if s == 0 else None)
            continue
        poly = x[k, np.r_[order, order[:1]], :2]
        ax.plot(poly[:, 0], poly[:, 1], color="0.35", lw=0.9, alpha=0.8,
                label="the team as the formation's polygon" if s == 0 else None)
        for i, c in enumerate(cols):
            ax.plot(x[k, i, 0], x[k, i, 1], "s", color=c, ms=4)
        if "heading" in ts:  # a robot with a heading (a unicycle): where it points at that instant
            th = ts["heading"][k]
            ax.quiver(x[k, :, 0], x[k, :, 1], np.cos(th), np.sin(th), color=cols, angles="xy", scale_units="xy",
                      scale=1.0 / (0.07 * max(span, 1e-3)), width=0.004, zorder=3,
                      label="heading" if s == 0 else None)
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
    _legend(ax, 4 if crowd else n + 3)
    return _save(fig, path)


def _frame_on(ax, a, b, margin=0.06):
    """Frame a projection on its data: the data's range and a margin on both axes, at equal scales (the axes'
    box takes the data's shape: a flat path gets a flat panel, not a square of empty space)."""
    for lim, v in ((ax.set_xlim, a), (ax.set_ylim, b)):
        lo, hi = float(np.nanmin(v)), float(np.nanmax(v))
        pad = max(hi - lo, 1e-3) * margin
        lim(lo - pad, hi + pad)
    ax.set_aspect("equal", adjustable="box")


def _paths_3d(ts, summary, path, instants):
    x = ts["x"]
    n = x.shape[1]
    cols = _colours(n)
    c_on, _ = _tasks(summary)
    order = np.arange(n)  # (as in paths)
    fig = _figure((15, 5.8), left=0.02, right=0.98, bottom=0.16, top=0.88, wspace=0.3)
    grid = fig.add_gridspec(1, 3, width_ratios=[1.25, 1, 1])
    ax3 = fig.add_subplot(grid[0], projection="3d")
    axy, axz = fig.add_subplot(grid[1]), fig.add_subplot(grid[2])
    ks = np.linspace(0, x.shape[0] - 1, instants).astype(int) if x.shape[0] else []
    crowd = n > CROWD
    lw = 0.5 if crowd else 1
    for i, c in enumerate(cols):
        ax3.plot(x[:, i, 0], x[:, i, 1], x[:, i, 2], color=c, lw=lw, label=_robot_label(i, n))
        axy.plot(x[:, i, 0], x[:, i, 1], color=c, lw=lw)
        axz.plot(x[:, i, 0], x[:, i, 2], color=c, lw=lw)
    if c_on and "desired_centroid" in ts:
        dc = ts["desired_centroid"]
        ax3.plot(dc[:, 0], dc[:, 1], dc[:, 2], "k--", lw=1, label="desired centroid")
        axy.plot(dc[:, 0], dc[:, 1], "k--", lw=1)
        axz.plot(dc[:, 0], dc[:, 2], "k--", lw=1)
    for s, k in enumerate(ks):  # the formation's polygon in grey: no robot has that colour
        if crowd:  # (as in paths: the team as points)
            ax3.scatter(x[k, :, 0], x[k, :, 1], x[k, :, 2], s=4, color="0.2",
                        label="the team at a few instants" if s == 0 else None)
            axy.scatter(x[k, :, 0], x[k, :, 1], s=4, color="0.2", zorder=3)
            axz.scatter(x[k, :, 0], x[k, :, 2], s=4, color="0.2", zorder=3)
            continue
        poly = x[k, np.r_[order, order[:1]], :]
        ax3.plot(poly[:, 0], poly[:, 1], poly[:, 2], color="0.35", lw=0.9,
                 label="the team as the formation's polygon" if s == 0 else None)
        axy.plot(poly[:, 0], poly[:, 1], color="0.35", lw=0.9)
        axz.plot(poly[:, 0], poly[:, 2], color="0.35", lw=0.9)
    ax3.set_xlabel("x [m]")
    ax3.set_ylabel("y [m]")
    ax3.set_zlabel("z [m]")
    axy.set_xlabel("x [m]")
    axy.set_ylabel("y [m]")
    axz.set_xlabel("x [m]")
    axz.set_ylabel("z [m]")
    axy.set_title("x–y", fontsize=9)
    axz.set_title("x–z", fontsize=9)
    _frame_on(axy, x[:, :, 0], x[:, :, 1])
    _frame_on(axz, x[:, :, 0], x[:, :, 2])
    for ax in (axy, axz):
        ax.grid(True, alpha=0.3)
    ax3.zaxis.labelpad = 2
    fig.suptitle(_title(summary, "Paths (3-D, with the x–y and x–z projections)"), fontsize=10)
    handles, labels = ax3.get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=min(len(labels), 7), fontsize=8, frameon=False,
               bbox_to_anchor=(0.5, 0.0))  # below the panels: it covers none of them
    return _save(fig, path)


def broadcasts(ts, summary, path):
    """Cumulative broadcasts per robot against time (each its own line style: the curves often coincide)."""
    t, fired = ts["t"], ts["fired"]
    n = fired.shape[1]
    fig = _figure((8.5, 4.5))
    ax = fig.subplots()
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
    fig = _figure((8.5, 4.5))
    ax = fig.subplots()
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
        _log(ax)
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
    fig = _figure((11, 2.3 * rows + 1.0), left=0.08, right=0.82, bottom=0.6 / (2.3 * rows + 1.0),
                  top=1 - 0.5 / (2.3 * rows + 1.0), hspace=0.35, wspace=0.08)
    axes = fig.subplots(rows, cols, sharex=True, sharey=True, squeeze=False)
    thr = _threshold_curve(det["settings"], t)
    colours = _colours(n)
    faults = summary.get("actuator_faults", [])
    for m in range(rows * cols):
        ax = axes[m // cols, m % cols]
        if m >= n:
            ax.set_visible(False)
            continue
        for k, c in enumerate(colours):
            ax.plot(t, np.maximum(r[:, m, k], 1e-9), color=c, lw=0.9, label=f"robot {k + 1}")
        ax.plot(t, thr, color="k", lw=1.0, ls="--", label="threshold")
        _log(ax)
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
    if "channel_busy" in ts:
        figs["channel.png"] = channel_load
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
    fig = _figure((8.5, 8.5), bottom=0.07, top=0.95, right=0.76, left=0.11)
    axes = fig.subplots(3, 1, sharex=True)
    n = len(summary.get("seeds", ()))
    for ax, (name, label, on) in zip(axes, panels):
        b = bands_of(series[name])
        colour = "tab:blue" if on else "0.6"
        ax.plot(t, np.maximum(b["mean"], 1e-16), color=colour, lw=1.2, ls="-" if on else "--",
                label=f"mean of {n} seeds" + ("" if on else " (not controlled)"))
        _log(ax)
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
        fig = _figure((9.5, 4.8), right=0.72)
        ax = fig.subplots()
        _log(ax)
        for (label, summary, ts), colour in zip(runs, colours):
            on = True if task is None else _tasks(summary)[task]
            ls = "-" if on else "--"
            text = label + ("" if on else " (not controlled)")
            if summary.get("ensemble"):
                b = bands_of(ts[key])
                ax.plot(ts["t"], np.maximum(b["mean"], 1e-16), color=colour, lw=1.2, ls=ls, label=f"{text}: mean")
                ax.fill_between(ts["t"], np.maximum(b["lo"], 1e-16), np.maximum(b["hi"], 1e-16), color=colour,
                                alpha=0.25, lw=0)
            else:
                series = ts["estimation_error"].max(axis=1) if key == "worst_estimation_error" else ts[key]
                ax.plot(ts["t"], np.maximum(series, 1e-16), color=colour, lw=1.1, ls=ls, label=text)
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


ERROR_LABELS = {"integral_estimation_error": r"$\int \max_i \|x - {}^i\hat{x}\|\,dt$ [m·s]",
                "final_estimation_error": r"final $\max_i \|x - {}^i\hat{x}\|$ [m]",
                "max_estimation_error": r"$\max_{t,i} \|x - {}^i\hat{x}\|$ [m]",
                "detection_delay_s": "detection delay [s]", "false_alarms": "false alarms"}


def pareto(path, rows: list[dict], keys: list[str], *, error_key: str, title: str, front, best=None,
           budget: dict | None = None) -> Path:
    """A sweep's broadcast ratio against its error: converged points, the Pareto front among them (mask
    ``front``) marked and labelled, the points that did not converge as crosses, never on the front, the
    chosen ``best`` row starred and the ``budget`` that chose it ({figure: max}) drawn where it is this
    figure's. Points whose error is not finite (a diverged run) are on no axis: left out. Labels of front
    points too close to one already written are left out, so none sits on another."""
    x = np.array([np.nan if r.get("broadcast_ratio") is None else r["broadcast_ratio"] for r in rows], dtype=float)
    y = np.array([np.nan if r.get(error_key) is None else r[error_key] for r in rows], dtype=float)
    conv = np.array([bool(r.get("converged")) for r in rows])
    front = np.asarray(front, dtype=bool) & conv
    shown = np.isfinite(x) & np.isfinite(y)
    # a log scale only where the errors span more than a decade (within one, its ticks say little)
    ylog = bool(shown.any() and np.all(y[shown] > 0) and y[shown].max() > 10 * y[shown].min())
    fig = _figure((10, 6.0), left=0.11, right=0.68)
    ax = fig.subplots()
    if ylog:
        _log(ax)
    if (~conv & shown).any():
        ax.scatter(x[~conv & shown], y[~conv & shown], s=34, marker="x", color="0.35", lw=1.2,
                   label="not converged\n(never on the front)", zorder=4)
    if (conv & shown).any():
        ax.scatter(x[conv & shown], y[conv & shown], s=16, color="tab:blue", alpha=0.6, label="converged", zorder=2)
    on = front & shown
    order = np.argsort(x[on], kind="stable")
    if on.any():
        ax.plot(x[on][order], y[on][order], "-o", color="tab:red", mfc="none", ms=8, lw=1.2,
                label="Pareto front of the converged", zorder=3)
    if budget and error_key in budget and np.isfinite(budget[error_key]):
        ax.axhline(budget[error_key], color="goldenrod", ls="--", lw=1.0,
                   label=f"budget: {error_key.replace('_', ' ')} ≤ {budget[error_key]:.3g}")
    ax.set_xlabel("broadcast ratio [broadcasts / (robots × steps)]")
    ax.set_ylabel(ERROR_LABELS.get(error_key, f"{error_key.replace('_', ' ')} [m]"))
    ax.set_title(title, fontsize=10)
    ax.grid(True, alpha=0.3)
    if on.any():  # the limits are final now: place the labels in display space
        ax.set_xlim(*ax.get_xlim())
        ax.set_ylim(*ax.get_ylim())
        placed: list = []
        idx = np.flatnonzero(on)[order]
        for n_label, i in enumerate(idx):
            px = ax.transData.transform((x[i], y[i]))
            above = n_label % 2 == 0  # neighbours along the front alternate above and below it
            spot = px + np.array([6.0, 9.0 if above else -13.0]) * DPI / 72.0
            if any(abs(spot[0] - q[0]) < 75.0 * DPI / 72.0 and abs(spot[1] - q[1]) < 11.0 * DPI / 72.0
                   for q in placed):
                continue  # it would sit on a label already written
            placed.append(spot)
            label = ", ".join(f"{k.split('.')[-1]}={_short(rows[i][k])}" for k in keys)
            ax.annotate(label, (x[i], y[i]), xytext=(6, 9 if above else -13), textcoords="offset points",
                        fontsize=7, color="tab:red",
                        bbox={"boxstyle": "round,pad=0.1", "fc": "white", "ec": "none", "alpha": 0.8})
    if best is not None and shown[best]:
        ax.scatter([x[best]], [y[best]], s=160, marker="*", color="gold", edgecolor="k", zorder=5,
                   label="best.toml: the fewest broadcasts\nwithin the budget")
    _legend(ax, 5)
    return _save(fig, path)


def _short(v):
    return f"{v:.3g}" if isinstance(v, float) else str(v)


def channel(rows, info, path):
    """``etswarm channel``: the medium's throughput and the collision probability of a sent frame against its
    load, beside the closed form where there is one (docs/guide/channel.md), and the received frames' delays."""
    from etswarm.network import channel as medium_

    sat = rows[0]["load"] == "saturated"
    n = int(info["stations"])
    x = np.array([float(r["stations"]) if sat else float(r["load"]) for r in rows])
    meas = {k: np.array([np.nan if r[k] is None else float(r[k]) for r in rows])
            for k in ("throughput", "collision_probability", "mean_delay_s", "p99_delay_s",
                      "theory_throughput", "theory_collision_probability")}
    fig = _figure((11, 4.2), legend=False, left=0.07, right=0.98, bottom=0.14, top=0.86, wspace=0.28)
    ax1, ax2 = fig.subplots(1, 2)
    mac = {"slotted_aloha": "slotted ALOHA", "csma": "CSMA (one backoff stage)", "tdma": "TDMA"}[info["mac"]]
    ax1.plot(x, meas["throughput"], "o", color="tab:blue", label="throughput, simulated")
    ax1.plot(x, meas["collision_probability"], "s", color="tab:red", label="collision probability, simulated")
    med = medium_.Medium(mac=info["mac"], bitrate_bps=info["bitrate_bps"], frame_bytes=info["frame_bytes"],
                         p=info["p"], cw=info["cw"], slot_s=info["slot_s"], difs_s=info["difs_s"],
                         tdma_slot_s=info["tdma_slot_s"])
    if len(x) > 1 and (sat or info["mac"] != "csma"):  # the closed form as a curve over the loads (stations)
        xs = np.arange(x.min(), x.max() + 1) if sat else np.linspace(x.min(), x.max(), 200)
        th = np.array([medium_.theory(med, int(v), None) if sat else medium_.theory(med, n, float(v)) for v in xs])
        ax1.plot(xs, th[:, 0], "-", color="tab:blue", lw=1, label="throughput, closed form")
        ax1.plot(xs, th[:, 1], "-", color="tab:red", lw=1, label="collision probability, closed form")
    elif np.isfinite(meas["theory_throughput"]).any():
        ax1.plot(x, meas["theory_throughput"], "x", color="k", ms=9, label="throughput, closed form")
        ax1.plot(x, meas["theory_collision_probability"], "+", color="k", ms=9,
                 label="collision probability, closed form")
    ax1.set_xlabel("stations" if sat else ("p, the probability a station sends in a slot"
                                           if info["mac"] == "slotted_aloha" else
                                           "load: a new frame per station and slot, with probability"))
    ax1.set_ylabel("fraction")
    ax1.set_ylim(0, 1.05)
    ax1.grid(True, alpha=0.3)
    ax1.legend(fontsize=8, loc="best")
    ax1.set_title("throughput (time carrying a received frame) and collisions", fontsize=9)
    ax2.plot(x, meas["mean_delay_s"] * 1e3, "o-", color="tab:green", label="mean")
    ax2.plot(x, meas["p99_delay_s"] * 1e3, "^--", color="tab:olive", label="99th percentile")
    ax2.set_xlabel(ax1.get_xlabel())
    ax2.set_ylabel("delay of a received frame [ms]")
    ax2.grid(True, alpha=0.3)
    ax2.legend(fontsize=8)
    ax2.set_title("from its arrival to the end of its airtime", fontsize=9)
    who = f"up to {n} stations, saturated" if sat else f"{n} stations"
    fig.suptitle(f"The medium alone: {mac}, {who}, {info['frame_bytes']} bytes a frame "
                 f"({info['frame_airtime_s'] * 1e3:.3g} ms at {info['bitrate_bps']:g} bit/s)", fontsize=10)
    return _save(fig, path)
