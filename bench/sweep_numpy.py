"""A sweep of the thesis scenario as a batched NumPy loop, the yardstick of ``etswarm sweep`` (issue 28).

What a researcher writes without etswarm to sweep (σ, δ̄) of the estimation-error trigger (2.69): every
point's state in one array with the points first, one Python loop over the steps, each step a few NumPy
operations over all points at once (the observer (2.57) on the directed ring, the controller (2.43) with
its two means, forward Euler). Robots, graph, gains and λ_M are the thesis scenario's, written out so that
the loop imports nothing of etswarm. The grid is ``bench/sweep.py``'s: σ = 0.1 ... 0.9 and δ̄ = 0.1 ... 10
(logarithmic), ``side`` values each.

Then it times the whole ``etswarm sweep`` command of the same points and checks, point by point, that the two
agree (the broadcasts exactly, the final errors to 1e-9): an independent implementation, so the ratio is of
the same work.

    python bench/sweep_numpy.py [--side 16] [--jobs 2] [--repeat 3]

Prints figures, and how many points the two agree on; asserts nothing.
"""

import argparse
import csv
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from common import ROOT, THESIS  # noqa: E402

N, n, dt, T = 4, 2, 1e-3, 12.0
K = round(T / dt)
ko, k1, k2 = 3.0, 1.0, 1.0
epsilon, lambda_m = 0.3, -0.8176351381425415
x0 = np.array([[0.0, 0.0], [0.5, 1.2], [1.0, 0.5], [0.6, 0.7]])
offsets = np.array([[-0.75, -0.75], [0.75, -0.75], [0.75, 0.75], [-0.75, 0.75]])
p0, pf, tf = np.array([0.0, 0.0]), np.array([10.0, 8.0]), 10.0


def grid(side: int):
    sig = [float(f"{v:.12g}") for v in np.linspace(0.1, 0.9, side)]
    dbar = [float(f"{v:.12g}") for v in np.geomspace(0.1, 10.0, side)]
    return np.array([(s, d) for s in sig for d in dbar])  # (P, 2), σ-major as the sweep's rows


def numpy_sweep(points: np.ndarray) -> dict:
    """Every point of ``points`` (P, 2: σ, δ̄) through the thesis run at once."""
    P = points.shape[0]
    level = points[:, 0] * points[:, 1] / N**2  # (P,)
    x = np.broadcast_to(x0, (P, N, n)).copy()
    xh = np.zeros((P, N, N, n))  # [point, agent, robot, dim]
    last = xh.copy()
    count = np.zeros((P, N), dtype=np.int64)
    ag = np.arange(N)
    for k in range(K + 1):
        t = k * dt
        dn = np.sqrt(((last - xh) ** 2).sum(axis=(2, 3)))  # (P, N)
        fire = (dn > 0) & (dn >= (level * np.exp((lambda_m + epsilon) * t))[:, None])
        last[fire] = xh[fire]
        count += fire
        if k == K:
            break
        tau = min(t / tf, 1.0)
        s1d = p0 + (pf - p0) * (3 * tau**2 - 2 * tau**3)
        ds1d = (pf - p0) * (6 * tau - 6 * tau**2) / tf if t < tf else np.zeros(n)
        held = np.roll(last, 1, axis=1)  # agent i holds robot i-1's last broadcast (the directed ring)
        rate = ko * (held - xh)
        rate[:, ag, ag] += ko * (x - xh[:, ag, ag])  # its own measured position
        mean_x = xh.mean(axis=2, keepdims=True)
        mean_f = (offsets - xh).mean(axis=2, keepdims=True)
        uhat = (ds1d + k1 * (s1d - mean_x)) + k2 * ((offsets - xh) - mean_f)
        u = uhat[:, ag, ag].copy()  # robot i applies agent i's own input
        xh = xh + dt * (rate + uhat)
        x = x + dt * u
    est = np.sqrt(((x[:, None] - xh) ** 2).sum(axis=(2, 3)))  # (P, N)
    tau = 1.0
    s1d = p0 + (pf - p0) * (3 * tau**2 - 2 * tau**3)
    cen = np.sqrt(((s1d - x.mean(axis=1)) ** 2).sum(axis=1))
    return {"broadcasts": count.sum(axis=1), "final_estimation_error": est.max(axis=1), "final_centroid_error": cen}


def etswarm_sweep(side: int, jobs: int, out: Path, wait: bool = False) -> float:
    """The whole command's wall time; by default ``pareto.png`` is drawn in the background after it returns,
    and that process is waited for, untimed, before the next command (it would take their cores)."""
    cmd = [sys.executable, "-m", "etswarm.app.cli", "sweep", str(THESIS), "--param", f"trigger.sigma=0.1:0.9:{side}",
           "--param", f"trigger.delta_bar=log:0.1:10:{side}", "--jobs", str(jobs), "--out", str(out), "--quiet"]
    env = {k: v for k, v in os.environ.items() if k != "ETSWARM_WAIT"}
    t0 = time.perf_counter()
    subprocess.run(cmd + (["--wait"] if wait else []), check=True, capture_output=True, cwd=ROOT, env=env)
    took = time.perf_counter() - t0
    end = time.monotonic() + 60
    while (out / ".pending").exists() and time.monotonic() < end:
        time.sleep(0.02)
    return took


def numpy_command(side: int) -> float:
    """The NumPy sweep as a whole command of its own (a fresh process: the import of NumPy included)."""
    t0 = time.perf_counter()
    subprocess.run([sys.executable, __file__, "--only-numpy", "--side", str(side)], check=True, capture_output=True)
    return time.perf_counter() - t0


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--side", type=int, default=16, help="values per parameter (side² points)")
    ap.add_argument("--jobs", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--only-numpy", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    points = grid(args.side)
    if args.only_numpy:
        numpy_sweep(points)
        return 0
    with tempfile.TemporaryDirectory() as tmp:
        etswarm_sweep(2, args.jobs, Path(tmp) / "warm")  # fills numba's cache
        ours, waited, theirs = [], [], []
        for r in range(args.repeat):  # interleaved
            ours.append(etswarm_sweep(args.side, args.jobs, Path(tmp) / f"s{r}"))
            theirs.append(numpy_command(args.side))
            waited.append(etswarm_sweep(args.side, args.jobs, Path(tmp) / f"w{r}", wait=True))
        with open(Path(tmp) / "s0" / "sweep.csv") as fh:
            rows = list(csv.DictReader(fh))
    ref = numpy_sweep(points)
    bad = 0
    for p, row in enumerate(rows):
        same = (float(row["trigger.sigma"]), float(row["trigger.delta_bar"])) == tuple(points[p])
        same = same and int(row["broadcasts"]) == int(ref["broadcasts"][p])
        for key in ("final_estimation_error", "final_centroid_error"):
            same = same and abs(float(row[key]) - ref[key][p]) <= 1e-9
        bad += not same
    P = len(points)
    print(f"{P} points of the thesis scenario (12 001 steps each), whole commands, median of {args.repeat}:")
    print(f"  etswarm sweep --jobs {args.jobs}   {statistics.median(ours):6.2f} s  ({min(ours):.2f}-{max(ours):.2f})")
    print(f"  ... --wait (pareto.png drawn before it returns) {statistics.median(waited):6.2f} s  "
          f"({min(waited):.2f}-{max(waited):.2f})")
    print(f"  batched NumPy loop        {statistics.median(theirs):6.2f} s  ({min(theirs):.2f}-{max(theirs):.2f})")
    ratios = [a / b for a, b in zip(ours, theirs)]
    print(f"  etswarm / NumPy: {statistics.median(ratios):.3f} (pair by pair, median; goal <= 0.15); with --wait "
          f"{statistics.median([a / b for a, b in zip(waited, theirs)]):.3f}")
    print(f"  the two agree on {P - bad} of {P} points (broadcasts exactly, final errors to 1e-9)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
