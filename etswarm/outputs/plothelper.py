"""``python -m etswarm.outputs.plothelper FOLDER``: the plot helper process (:class:`etswarm.outputs.runfolder.PlotHelper`).

It imports matplotlib at once, then draws what one JSON line on stdin names:
``{"out": PLOTS_DIR, "figures": [...]}`` (figures of the run folder FOLDER, read
back from its data) or ``{"pareto": {...}}`` (a sweep's figure, its arguments
given); end of input: nothing.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path


def main(folder) -> int:
    from etswarm.outputs import plots

    line = sys.stdin.readline()
    if not line.strip():
        return 0
    job = json.loads(line)
    plots.set_formats(job.get("formats", ["png"]))
    if "pareto" in job:
        a = job["pareto"]
        plots.pareto(a["path"], a["rows"], a["keys"], error_key=a["error_key"], title=a["title"], front=a["front"],
                     best=a.get("best"), budget=a.get("budget"))
        return 0
    from etswarm.outputs import runfolder

    summary, ts = runfolder.load(folder)
    figs = plots.figures(ts)
    for name in job["figures"]:
        figs[name](ts, summary, Path(job["out"]) / name)
    return 0


if __name__ == "__main__":
    from etswarm.runtime import stopping

    stopping.arm_fast_exit()
    stopping.exit_now(main(sys.argv[1]) if len(sys.argv) == 2 else 2)
