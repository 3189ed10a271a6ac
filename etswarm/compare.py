"""``etswarm compare``: runs side by side — a table of their summaries and overlay plots of their errors."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from etswarm import runfolder

COLUMNS = ("run", "mode", "trigger", "tasks", "broadcasts", "delivered", "lost", "final_est", "max_est",
           "final_centroid", "final_formation", "converge_s")


def row(run_dir: Path, summary: dict, ts: dict) -> dict:
    """One run's line of the comparison table."""
    net = (summary.get("network") or {}).get("totals")
    msgs = summary.get("messages") or {}
    delivered = net["delivered"] if net else sum((msgs.get("estimate_delivered") or {}).values()) or None
    lost = (net["lost"] + net["cut"] + net["dropped"]) if net else 0
    worst = ts["estimation_error"].max(axis=1)
    tol = summary.get("tolerance", 1e-2)
    conv = runfolder.time_to_converge(worst, ts["t"], tol)
    f = summary["final"]
    return {
        "run": str(run_dir), "mode": summary.get("mode", "?"), "trigger": summary.get("trigger"),
        "tasks": summary.get("tasks"), "broadcasts": summary.get("broadcasts_total", sum(summary["broadcasts"])),
        "delivered": delivered, "lost": lost,
        "final_est": max(f["estimation_error"]) if f["estimation_error"] else None,
        "max_est": max(summary["max_estimation_error"]) if summary.get("max_estimation_error") else None,
        "final_centroid": f["centroid_error"], "final_formation": f["formation_error"], "converge_s": conv,
    }


def table(rows: list[dict]) -> str:
    """The rows as an aligned text table (errors in m, times in s)."""
    def fmt(v):
        if v is None:
            return "-"
        if isinstance(v, float):
            return f"{v:.3g}"
        return str(v)

    cells = [list(COLUMNS)] + [[fmt(r[c]) for c in COLUMNS] for r in rows]
    widths = [max(len(r[i]) for r in cells) for i in range(len(COLUMNS))]
    lines = ["  ".join(c.rjust(w) if i else c.ljust(w) for i, (c, w) in enumerate(zip(r, widths))) for r in cells]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)


def plot(runs: list[tuple[str, dict, dict]], out: Path) -> list[Path]:
    """Overlay plots of the runs' errors: worst estimation error, centroid and formation errors."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    written = []
    specs = [("estimation_errors.png", "worst estimation error max_i ‖x − ⁱx̂‖ [m]",
              lambda ts: ts["estimation_error"].max(axis=1)),
             ("centroid_errors.png", "centroid error ‖σ1d − J1 x‖ [m]", lambda ts: ts["centroid_error"]),
             ("formation_errors.png", "formation error ‖σ2d − J2 x‖ [m]", lambda ts: ts["formation_error"])]
    for name, ylabel, get in specs:
        fig, ax = plt.subplots(figsize=(8.5, 4.8))
        for label, summary, ts in runs:
            ax.semilogy(ts["t"], np.maximum(get(ts), 1e-16), lw=1.1, label=label)
        ax.set_xlabel("time [s]")
        ax.set_ylabel(ylabel)
        ax.set_title(f"{len(runs)} runs compared", fontsize=10)
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper right", fontsize=7)
        fig.tight_layout()
        fig.savefig(out / name, dpi=110)
        plt.close(fig)
        written.append(out / name)
    return written
