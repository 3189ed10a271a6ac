"""Sweep figures: 256 and 1024 points of the thesis scenario (12 s at 1 ms, N = 4), start-up included.

    python bench/sweep.py [--jobs 2]

Each figure is the wall time of a whole `etswarm sweep` command (a fresh
process: imports, validation, the runs, sweep.csv, pareto.png: ``--wait``, so the
figure the command draws in the background by default is in), measured
after one warm-up so numba's compile cache is filled. Prints; asserts nothing.
"""

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from common import ROOT, THESIS  # noqa: E402


def sweep(n_side, jobs, out):
    cmd = [sys.executable, "-m", "etswarm.app.cli", "sweep", str(THESIS), "--param", f"trigger.sigma=0.1:0.9:{n_side}",
           "--param", f"trigger.delta_bar=log:0.1:10:{n_side}", "--jobs", str(jobs), "--out", str(out), "--quiet",
           "--wait"]
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, capture_output=True, cwd=ROOT)
    return time.perf_counter() - t0


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--jobs", type=int, default=os.cpu_count() or 1)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        sweep(2, args.jobs, Path(tmp) / "warm")
        for side in (16, 32):
            wall = sweep(side, args.jobs, Path(tmp) / f"s{side}")
            n = side * side
            print(f"{n:5d} points, --jobs {args.jobs}: {wall:6.2f} s wall, start-up included "
                  f"({1e3 * wall / n:.2f} ms per point)")


if __name__ == "__main__":
    main()
