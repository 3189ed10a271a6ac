"""The thesis's figures 3.3-3.6 for one run, plus cumulative broadcasts (I/O only).

Every function takes the arrays of ``timeseries.npz`` (a dict) and writes PNGs.
"""

from __future__ import annotations

import logging
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

logger = logging.getLogger(__name__)

DPI = 110


def _colours(n):
    cmap = plt.get_cmap("tab10" if n <= 10 else "viridis")
    return [cmap(i if n <= 10 else i / max(n - 1, 1)) for i in range(n)]


def _title(summary, what):
    return f"{what} — {summary.get('name', '')}: trigger {summary.get('trigger')}, tasks {summary.get('tasks')}"


def _legend(ax, n):
    if n <= 12:
        ax.legend(loc="upper right", fontsize=8, ncol=2 if n > 6 else 1)


def _faults(ax, summary):
    """Shade the fault intervals of a run (SPEC §7) on a time axis."""
    net = summary.get("network") or {}
    shown = set()
    colours = {"cut": "tab:orange", "partition": "tab:purple", "crash": "tab:red"}
    for f in net.get("faults", []):
        label = f"{f['kind']} {f['what']}"
        ax.axvspan(f["start_s"], f["end_s"], color=colours.get(f["kind"], "0.5"), alpha=0.12,
                   label=label if label not in shown else None)
        shown.add(label)


def _save(fig, path):
    fig.tight_layout()
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    return path


def estimation_errors(ts, summary, path):
    """Thesis fig. 3.3: ``||x - ^i x̂||`` per robot, linear and log scale."""
    t, e = ts["t"], ts["estimation_error"]
    n = e.shape[1]
    fig, axes = plt.subplots(2, 1, figsize=(8, 6.5), sharex=True)
    for i, c in enumerate(_colours(n)):
        axes[0].plot(t, e[:, i], color=c, lw=1, label=f"robot {i + 1}")
        axes[1].semilogy(t, np.maximum(e[:, i], 1e-16), color=c, lw=1, label=f"robot {i + 1}")
    axes[0].set_ylabel("estimation error ‖x − ⁱx̂‖ [m]")
    axes[1].set_ylabel("estimation error [m] (log)")
    axes[1].set_xlabel("time [s]")
    axes[0].set_title(_title(summary, "Estimation errors"))
    for ax in axes:
        _faults(ax, summary)
        ax.grid(True, alpha=0.3)
    _legend(axes[0], n + 3)
    return _save(fig, path)


def tracking_errors(ts, summary, path):
    """Thesis fig. 3.4: centroid and formation tracking errors."""
    t = ts["t"]
    fig, ax = plt.subplots(figsize=(8, 4.5))
    ax.plot(t, ts["centroid_error"], lw=1.2, label="centroid ‖σ1d − J1 x‖")
    ax.plot(t, ts["formation_error"], lw=1.2, label="formation ‖σ2d − J2 x‖")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("tracking error [m]")
    ax.set_title(_title(summary, "Tracking errors"))
    _faults(ax, summary)
    ax.grid(True, alpha=0.3)
    ax.legend(loc="upper right", fontsize=8)
    return _save(fig, path)


def messages_lost(ts, summary, path, window_s=0.1):
    """Messages that did not get through (lost, cut, or sent to a crashed agent) per second."""
    t, missed = ts["t"], ts["missed_messages"]
    dt = float(t[1] - t[0]) if t.size > 1 else 1.0
    w = max(1, int(round(window_s / dt)))
    rate = np.zeros_like(t)
    rate[w:] = (missed[w:] - missed[:-w]) / (w * dt)
    fig, ax = plt.subplots(figsize=(8, 4))
    ax.plot(t, rate, lw=1, color="tab:red", label=f"lost, cut or dropped (over {window_s:g} s)")
    _faults(ax, summary)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("messages lost per second [1/s]")
    ax.set_title(_title(summary, "Messages lost"))
    ax.grid(True, alpha=0.3)
    ax.legend(loc="upper right", fontsize=8)
    return _save(fig, path)


def time_update(ts, summary, path, detail_s=(1.0, 1.05)):
    """Thesis figs. 3.5/3.15: time of each robot's latest broadcast against time, whole run and a detail."""
    t, lu = ts["t"], ts["last_update"]
    n = lu.shape[1]
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.5))
    lo, hi = detail_s
    if t.size and t[-1] < hi:
        lo, hi = 0.0, min(float(t[-1]), 0.05)
    sel = (t >= lo) & (t <= hi)
    for i, c in enumerate(_colours(n)):
        axes[0].step(t, lu[:, i], where="post", color=c, lw=1, label=f"robot {i + 1}")
        axes[1].step(t[sel], lu[sel, i], where="post", color=c, lw=1, marker=".", ms=3, label=f"robot {i + 1}")
    for ax in axes:
        ax.set_xlabel("time [s]")
        ax.set_ylabel("time of latest broadcast [s]")
        ax.grid(True, alpha=0.3)
    axes[0].set_title(_title(summary, "Time update"), fontsize=9)
    axes[1].set_title(f"detail {lo:g}–{hi:g} s", fontsize=9)
    _legend(axes[1], n)
    return _save(fig, path)


def paths(ts, summary, path, instants=4):
    """Thesis fig. 3.6: paths travelled, the desired centroid path and the formation at a few instants."""
    x = ts["x"]
    n = x.shape[1]
    cols = _colours(n)
    fig, ax = plt.subplots(figsize=(7.5, 6.5))
    for i, c in enumerate(cols):
        ax.plot(x[:, i, 0], x[:, i, 1], color=c, lw=1, label=f"robot {i + 1}")
        ax.plot(x[0, i, 0], x[0, i, 1], "o", color=c, ms=5)
    if "desired_centroid" in ts:
        dc = ts["desired_centroid"]
        ax.plot(dc[:, 0], dc[:, 1], "k--", lw=1, label="desired centroid")
    ax.plot(x[:, :, 0].mean(axis=1), x[:, :, 1].mean(axis=1), color="0.4", lw=0.8, label="centroid")
    ks = np.linspace(0, x.shape[0] - 1, instants).astype(int) if x.shape[0] else []
    for k in ks:
        poly = np.vstack([x[k, :, :2], x[k, :1, :2]])
        ax.plot(poly[:, 0], poly[:, 1], color="0.5", lw=0.8, alpha=0.8)
        for i, c in enumerate(cols):
            ax.plot(x[k, i, 0], x[k, i, 1], "s", color=c, ms=4)
        if "t" in ts:
            ax.annotate(f"t = {ts['t'][k]:.1f} s", x[k, :, :2].max(axis=0), fontsize=7, color="0.3")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_title(_title(summary, "Paths"), fontsize=9)
    ax.grid(True, alpha=0.3)
    if n <= 12:
        ax.legend(loc="lower right", fontsize=8)
    return _save(fig, path)


def broadcasts(ts, summary, path):
    """Cumulative broadcasts per robot against time."""
    t, fired = ts["t"], ts["fired"]
    n = fired.shape[1]
    fig, ax = plt.subplots(figsize=(8, 4.5))
    cum = np.cumsum(fired, axis=0)
    for i, c in enumerate(_colours(n)):
        ax.plot(t, cum[:, i], color=c, lw=1, label=f"robot {i + 1}")
    ax.plot(t, np.arange(1, t.size + 1), "k:", lw=1, label="every step")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("broadcasts so far [messages]")
    ax.set_title(_title(summary, "Cumulative broadcasts"))
    ax.grid(True, alpha=0.3)
    _legend(ax, n + 1)
    return _save(fig, path)


def latency(ts, summary, path):
    """Histogram of the one-way transport latency of estimate messages, per link (realtime runs)."""
    lat, link = ts["latency_ms"], ts["latency_link"]
    fig, ax = plt.subplots(figsize=(8, 4.5))
    pairs = sorted({(int(j), int(i)) for j, i in link}, key=lambda p: (p[1], p[0]))
    if lat.size:
        hi = max(float(np.percentile(lat, 99.9)), 1e-3)
        bins = np.linspace(0.0, hi * 1.05, 60)
        many = len(pairs) > 8
        if many:
            ax.hist(np.clip(lat, 0, bins[-1]), bins=bins, color="tab:blue", alpha=0.8, label="every link")
        else:
            for (j, i), c in zip(pairs, _colours(len(pairs))):
                sel = (link[:, 0] == j) & (link[:, 1] == i)
                ax.hist(np.clip(lat[sel], 0, bins[-1]), bins=bins, histtype="step", color=c, lw=1.2, label=f"{j}→{i}")
        med = float(np.median(lat))
        ax.axvline(med, color="k", ls=":", lw=1, label=f"median {med:.3f} ms")
        _legend(ax, (1 if many else len(pairs)) + 1)
    ax.set_xlabel("one-way latency of an estimate message [ms]")
    ax.set_ylabel("messages")
    ax.set_title(_title(summary, "Transport latency"))
    ax.grid(True, alpha=0.3)
    return _save(fig, path)


FIGURES = {
    "estimation_errors.png": estimation_errors,
    "tracking_errors.png": tracking_errors,
    "time_update.png": time_update,
    "paths.png": paths,
    "broadcasts.png": broadcasts,
}


HELPER_SHARE = ("time_update.png", "paths.png", "latency.png")  # what a helper process draws (about half)


def figures(ts: dict) -> dict:
    """The figures of a run with these time series: file name -> drawing function."""
    figs = dict(FIGURES)
    if "missed_messages" in ts:
        figs["messages_lost.png"] = messages_lost
    if "latency_ms" in ts:
        figs["latency.png"] = latency
    return figs


def draw_all(ts: dict, summary: dict, out_dir: str | Path, *, helper=None) -> list[Path]:
    """Draw every figure of a run into ``out_dir``; returns the written paths.

    ``helper``: a :class:`etswarm.runfolder.PlotHelper` draws :data:`HELPER_SHARE` meanwhile, from its run
    folder (whose data must be written by now); a figure it did not draw is drawn here after all."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    figs = figures(ts)
    away = [name for name in figs if name in HELPER_SHARE] if helper is not None else []
    if away:
        for name in away:
            (out / name).unlink(missing_ok=True)  # (a figure left from an earlier drawing is not this one)
        if not helper.draw(out, away):
            away = []
    written = {name: fn(ts, summary, out / name) for name, fn in figs.items() if name not in away}
    if away:
        helper.wait()
        for name in away:
            written[name] = out / name if (out / name).exists() else figs[name](ts, summary, out / name)
    return [written[name] for name in figs]


# ----------------------------------------------------------------------------- a sweep's figure


def pareto(path, rows: list[dict], keys: list[str], *, error_key: str, title: str, front) -> Path:
    """A sweep's broadcast ratio against its error, converged or not, the Pareto front (mask ``front``) marked
    and (up to 12 of it) labelled. Points whose error is not finite (a diverged run) are on no axis: left out."""
    x = np.array([r["broadcast_ratio"] for r in rows], dtype=float)
    y = np.array([r[error_key] for r in rows], dtype=float)
    conv = np.array([bool(r["converged"]) for r in rows])
    front = np.asarray(front, dtype=bool)
    shown = np.isfinite(x) & np.isfinite(y)
    ylog = bool(np.all(y[shown] > 0)) and shown.any()
    fig, ax = plt.subplots(figsize=(8.8, 6.0))
    ax.scatter(x[conv & shown], y[conv & shown], s=14, color="tab:blue", alpha=0.6, label="converged", zorder=2)
    ax.scatter(x[~conv & shown], y[~conv & shown], s=22, marker="x", color="0.5", alpha=0.7, label="not converged",
               zorder=2)
    on = front & shown
    order = np.argsort(x[on], kind="stable")
    ax.plot(x[on][order], y[on][order], "-o", color="tab:red", mfc="none", ms=7, lw=1.2, label="Pareto front",
            zorder=3)
    idx = np.flatnonzero(on)[order]
    for i in idx[:: max(1, len(idx) // 12)]:
        label = ", ".join(f"{k.split('.')[-1]}={_short(rows[i][k])}" for k in keys)
        ax.annotate(label, (x[i], y[i]), xytext=(4, 4), textcoords="offset points", fontsize=7, color="tab:red")
    if ylog:
        ax.set_yscale("log")
    ylabel = {"integral_estimation_error": r"$\int \max_i \|x - {}^i\hat{x}\|\,dt$ [m·s]"}.get(error_key,
                                                                                             f"{error_key} [m]")
    ax.set_xlabel("broadcast ratio [broadcasts / (robots × steps)]")
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=10)
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    return _save(fig, path)


def _short(v):
    return f"{v:.3g}" if isinstance(v, float) else str(v)
