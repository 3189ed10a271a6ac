"""``python -m etswarm.outputs.plothelper FOLDER``: the plot helper process (:class:`etswarm.outputs.runfolder.PlotHelper`).

It imports matplotlib at once, then draws what one JSON line on stdin names:
``{"out": PLOTS_DIR, "figures": [...]}`` (figures of the run folder FOLDER, read
back from its data) or ``{"pareto": {...}}`` (a sweep's figure, its arguments
given); end of input: nothing. A job with ``"pending"`` (a file's path) is one nobody waits for: the
helper removes that file when it is done, and writes what failed to ``"log"``.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path


def main(folder) -> int:
    import threading

    # the job is read while matplotlib is imported: a sender of a long job (a sweep's rows pass a pipe's
    # 64 kB) is not held until the import is done
    got = []
    reader = threading.Thread(target=lambda: got.append(sys.stdin.readline()), daemon=True)
    reader.start()
    try:
        from etswarm.outputs import plots
    except Exception:
        plots = None  # (said below, for a job nobody waits for; else the caller draws it)
    reader.join()
    line = got[0] if got else ""
    if not line.strip():
        return 0
    job = json.loads(line)
    if "pareto" in job:
        a = job["pareto"]
        try:
            if plots is None:
                from etswarm.outputs import plots  # (raises again: what failed goes to the log)
            plots.set_formats(job.get("formats", ["png"]))
            plots.pareto(a["path"], a["rows"], a["keys"], error_key=a["error_key"], title=a["title"],
                         front=a["front"], best=a.get("best"), budget=a.get("budget"))
        except Exception as exc:  # noqa: BLE001 - detached, nobody else would see it fail
            if "pending" not in job:
                raise  # (the caller draws it itself)
            with open(job["log"], "a") as log:
                log.write(f"etswarm: {Path(a['path']).name} was not drawn: {type(exc).__name__}: {exc}\n")
            return 1
        finally:
            if "pending" in job:
                Path(job["pending"]).unlink(missing_ok=True)
        return 0
    if plots is None:
        return 1
    plots.set_formats(job.get("formats", ["png"]))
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
