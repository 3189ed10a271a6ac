"""The files of ``etswarm channel``: ``channel.csv``, ``summary.json`` and the figure of the medium against theory."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

COLUMNS = ("load", "throughput", "collision_probability", "mean_delay_s", "p99_delay_s", "frame_airtime_s",
           "theory_throughput", "theory_collision_probability", "stations", "sent", "received", "superseded")


def write(out: Path, rows: list[dict], info: dict, *, formats=("png",)) -> None:
    """``channel.csv`` (one row per load, :data:`COLUMNS`), ``summary.json`` (the medium and the rows) and
    ``channel.png``."""
    out.mkdir(parents=True, exist_ok=True)
    with open(out / "channel.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=COLUMNS)
        w.writeheader()
        for r in rows:
            w.writerow({k: ("" if r[k] is None else r[k]) for k in COLUMNS})
    (out / "summary.json").write_text(json.dumps(_finite({"channel": info, "rows": rows}), indent=1,
                                                 allow_nan=False))
    from etswarm.outputs import plots

    plots.set_formats(formats)
    plots.channel(rows, info, out / "channel.png")


def _finite(v):
    """JSON has no NaN: a number that is not finite (a delay with no frame received) is null."""
    if isinstance(v, dict):
        return {k: _finite(x) for k, x in v.items()}
    if isinstance(v, list):
        return [_finite(x) for x in v]
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v
