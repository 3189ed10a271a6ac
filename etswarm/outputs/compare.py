"""``etswarm compare``: runs and ensembles side by side — a table of their figures (with 95 % intervals for an
ensemble), as text, CSV or JSON, and overlay plots of their errors."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

from etswarm.engine.summary import time_to_converge
from etswarm.maths import stats

COLUMNS = ("run", "mode", "trigger", "tasks", "seeds", "broadcasts", "delivered", "lost", "final_est", "max_est",
           "final_centroid", "final_formation", "converge_s")
NUMBERS = ("broadcasts", "delivered", "lost", "final_est", "max_est", "final_centroid", "final_formation",
           "converge_s")
# an ensemble's figure behind each column
ENSEMBLE_FIGURE = {"broadcasts": "broadcasts", "delivered": "delivered", "lost": "lost",
                   "final_est": "final_estimation_error", "max_est": "max_estimation_error",
                   "final_centroid": "final_centroid_error", "final_formation": "final_formation_error"}
NOT_DELIVERED = ("lost", "cut", "dropped")  # what did not get through (stale ones did, superseded)
DETECTION = ("detect_s", "false_alarms")  # with fault detection: the team's detection delay [s], its false alarms


def labels(runs: list[tuple[Path, dict]]) -> list[str]:
    """Each run's label: its config's name, with what tells equal names apart (mode, trigger, tasks, seeds,
    and at last the folder)."""
    def base(summary):
        return str(summary.get("name") or "?")

    out = [base(s) for _, s in runs]
    for extra in ("mode", "trigger", "tasks"):
        dup = {lab for lab in out if out.count(lab) > 1}
        if not dup:
            break
        values = {lab: {str(s.get(extra)) for (_, s), l2 in zip(runs, out) if l2 == lab} for lab in dup}
        out = [f"{lab} {s.get(extra)}" if lab in dup and len(values[lab]) > 1 else lab
               for lab, (_, s) in zip(out, runs)]
    out = [f"{lab} ({len(s['seeds'])} seeds)" if s.get("ensemble") else lab for lab, (_, s) in zip(out, runs)]
    if len(set(out)) < len(out):
        out = [f"{lab} [{Path(d).name}]" if out.count(lab) > 1 else lab for lab, (d, _) in zip(out, runs)]
    return out


def row(run_dir: Path, summary: dict, ts: dict, label: str | None = None) -> dict:
    """One run's line of the comparison table; an ensemble's numbers are intervals (``stats.interval``)."""
    tol = summary.get("tolerance", 1e-2)
    head = {"run": label or str(run_dir), "folder": str(run_dir), "mode": summary.get("mode", "?"),
            "trigger": summary.get("trigger"), "tasks": summary.get("tasks")}
    if summary.get("ensemble"):
        figs = summary.get("figures", {})
        worst = stats.bands(ts["worst_estimation_error"])["mean"]
        return {**head, "seeds": len(summary.get("seeds", ())),
                **{col: figs.get(name) for col, name in ENSEMBLE_FIGURE.items()},
                "converge_s": time_to_converge(worst, ts["t"], tol)}  # of the mean error
    net = (summary.get("network") or {}).get("totals")
    msgs = summary.get("messages") or {}
    delivered = net["delivered"] if net else sum((msgs.get("estimate_delivered") or {}).values()) or None
    lost = sum(net.get(c, 0) for c in NOT_DELIVERED) if net else 0
    worst = ts["estimation_error"].max(axis=1)
    f = summary["final"]
    det = summary.get("detection")
    return {
        **({"detect_s": det.get("detection_delay_s"), "false_alarms": det.get("false_alarms")} if det else {}),
        **head, "seeds": 1, "broadcasts": summary.get("broadcasts_total", sum(summary["broadcasts"])),
        "delivered": delivered, "lost": lost,
        "final_est": max(f["estimation_error"]) if f["estimation_error"] else None,
        "max_est": max(summary["max_estimation_error"]) if summary.get("max_estimation_error") else None,
        "final_centroid": f["centroid_error"], "final_formation": f["formation_error"],
        "converge_s": time_to_converge(worst, ts["t"], tol),
    }


def _mean(v):
    return v.get("mean") if isinstance(v, dict) else v


def _fmt(v) -> str:
    if v is None:
        return "-"
    if isinstance(v, dict):  # an interval
        if v.get("mean") is None:
            return "-"
        text = _fmt(v["mean"])
        return text + (f" [{_fmt(v['ci95'][0])}, {_fmt(v['ci95'][1])}]" if v.get("ci95") else "")
    if isinstance(v, float):
        return f"{v:.0f}" if abs(v) >= 1000 else f"{v:.3g}"  # a mean count: every digit, no exponent
    return str(v)


def columns(rows: list[dict]) -> tuple:
    """The table's columns: :data:`COLUMNS`, and the detection figures when a run detects."""
    return COLUMNS + (DETECTION if any(c in r for r in rows for c in DETECTION) else ())


def table(rows: list[dict]) -> str:
    """The rows as an aligned text table (errors in m, times in s; an ensemble's mean [95 % interval]; with
    fault detection the team's detection delay [s] and its false alarms)."""
    cols = columns(rows)
    cells = [list(cols)] + [[_fmt(r.get(c)) for c in cols] for r in rows]
    widths = [max(len(r[i]) for r in cells) for i in range(len(cols))]
    lines = ["  ".join(c.rjust(w) if i else c.ljust(w) for i, (c, w) in enumerate(zip(r, widths))) for r in cells]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)


def flat(r: dict, extra=()) -> dict:
    """A row with each number as ``col``, ``col_ci95_lo``, ``col_ci95_hi`` (empty for a single run)."""
    out = {c: r[c] for c in ("run", "folder", "mode", "trigger", "tasks", "seeds")}
    for c in NUMBERS + tuple(extra):
        v = r.get(c)
        out[c] = _mean(v)
        ci = v.get("ci95") if isinstance(v, dict) else None
        out[f"{c}_ci95_lo"], out[f"{c}_ci95_hi"] = ci if ci else (None, None)
    return out


def write_csv(path, rows: list[dict]) -> None:
    """The table as CSV: a column per figure and its 95 % interval's ends."""
    extra = columns(rows)[len(COLUMNS):]
    flats = [flat(r, extra) for r in rows]
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(flats[0]), lineterminator="\n")
        w.writeheader()
        for f in flats:
            w.writerow({k: "" if v is None else v for k, v in f.items()})


def write_json(path, rows: list[dict]) -> None:
    """The table as JSON: a list of rows; an ensemble's figures as ``{n, mean, std, ci95}``."""
    def clean(v):
        if isinstance(v, float) and not math.isfinite(v):
            return None
        if isinstance(v, dict):
            return {k: clean(x) for k, x in v.items()}
        if isinstance(v, list):
            return [clean(x) for x in v]
        return v

    Path(path).write_text(json.dumps([clean(r) for r in rows], indent=1) + "\n")


def plot(runs: list[tuple[str, dict, dict]], out: Path, *, formats=("png",)) -> list[Path]:
    """Overlay plots of the runs' errors (:func:`etswarm.outputs.plots.compare`), an ensemble as its mean and band."""
    from etswarm.outputs import plots

    plots.set_formats(formats)
    out.mkdir(parents=True, exist_ok=True)
    return plots.compare(runs, out, bands_of=stats.bands)
