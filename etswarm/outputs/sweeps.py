"""A sweep's files: ``sweep.csv``, ``best.toml`` and ``pareto.png`` (I/O only; the sweep is :mod:`etswarm.engine.sweep`)."""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np
import tomli_w

from etswarm.engine.sweep import DETECTION_FIGURES, ROW_FIGURES, Point, front_mask


def write_csv(path: Path, rows: list[dict], keys_: list[str], *, front=None) -> None:
    """``sweep.csv``: a column per swept key, then :data:`ROW_FIGURES` (and their spread over seeds, if any),
    ``pareto`` (on the front of the converged) and ``error`` (why a point did not run); booleans true/false."""
    extra = [c for c in rows[0] if c.endswith(("_std", "_ci95_lo", "_ci95_hi"))] if rows else []
    seeds = ["seed"] if any("seed" in r for r in rows) and "seed" not in keys_ else []
    counts = ["seeds"] if any("seeds" in r for r in rows) else []
    det = [c for c in DETECTION_FIGURES if any(c in r for r in rows)]
    cols = list(keys_) + seeds + counts + list(ROW_FIGURES) + det + extra + ["pareto", "error"]
    front = np.zeros(len(rows), dtype=bool) if front is None else front

    def fmt(v):
        if v is None:
            return ""
        return ("true" if v else "false") if isinstance(v, bool | np.bool_) else v

    with open(path, "w", newline="") as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(cols)
        for r, on in zip(rows, front):
            w.writerow([fmt(bool(on)) if c == "pareto" else fmt(r.get(c)) for c in cols])


def write_best(path: Path, point: Point, budget_words: str) -> None:
    swept = ", ".join(f"{k} = {v!r}" for k, v in point.values.items())
    path.write_text(f"# best sweep point: fewest broadcasts among the converged within the budget {budget_words}\n"
                    f"# ({swept})\n" + tomli_w.dumps(point.scn.to_dict()))


def plot_pareto(path: Path, rows: list[dict], keys_: list[str], *, error_key: str, title: str, helper=None,
                best=None, budget: dict | None = None, formats=("png",), wait: bool = True) -> bool:
    """``pareto.png``: broadcast ratio against error, the front of the converged points marked
    (:func:`etswarm.outputs.plots.pareto`), the ``best`` row starred, the ``budget`` that chose it drawn.

    ``helper``: a :class:`etswarm.outputs.runfolder.PlotHelper` started with the sweep (its matplotlib import
    overlaps the runs) draws it; if it does not deliver, it is drawn here. Not ``wait``: the helper draws it
    after this process is gone, the folder holding :data:`etswarm.outputs.runfolder.PENDING` until it has (and
    :data:`~etswarm.outputs.runfolder.LOG` if it failed). True when it is drawn by then, False when it is
    being drawn in the background.
    """
    front = front_mask(rows, error_key).tolist()
    clean = [{k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in r.items()} for r in rows]
    args = {"path": str(path), "rows": clean, "keys": list(keys_), "error_key": error_key, "title": title,
            "front": front, "best": best, "budget": budget}
    path = Path(path)
    for fmt in formats:
        path.with_suffix("." + fmt).unlink(missing_ok=True)
    job = {"pareto": args, "formats": list(formats)}
    if helper is not None and not wait:
        from etswarm.outputs.runfolder import LOG, mark_pending

        marker = mark_pending(path.parent, figure=path.name)
        if helper.send({**job, "pending": str(marker), "log": str(path.parent / LOG)}):
            helper.detach()
            return False
        marker.unlink(missing_ok=True)
        helper = None  # (it could not take the job: drawn here)
    if helper is not None and helper.send(job):
        helper.wait()
        if all(path.with_suffix("." + f).exists() for f in formats):
            return True
    from etswarm.outputs import plots

    plots.set_formats(formats)
    plots.pareto(path, clean, list(keys_), error_key=error_key, title=title, front=front, best=best, budget=budget)
    return True
