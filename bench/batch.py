"""Batch-engine figures: wall time of one thesis run per trigger, and steps/s for N = 4, 16, 64 (ring).

Prints figures; asserts nothing. Engine wall time is the stepping alone (``wall_time_s``),
measured after a warm-up run so numba's compilation is not counted.

    python bench/batch.py [--repeat 5]
"""

import argparse
import statistics
import sys
import time

sys.path.insert(0, str(__import__("pathlib").Path(__file__).parent))
from common import THESIS, ring_team_overrides  # noqa: E402

from etswarm.engine import batch  # noqa: E402
from etswarm import scenario
from etswarm.maths.analysis import design  # noqa: E402


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--sizes", default="4,16,64")
    args = ap.parse_args()

    t0 = time.perf_counter()
    batch.simulate(scenario.load(THESIS, overrides=["duration=0.01"]))
    print(f"warm-up (import cache / compile): {time.perf_counter() - t0:.2f} s")

    print("\nthesis scenario, 12 001 steps, N = 4 (engine wall time, median of %d):" % args.repeat)
    for kind in ("always", "periodic", "estimation_error", "lyapunov"):
        scn = scenario.load(THESIS, trigger=kind)
        dsg = design(scn)
        times, res = [], None
        for _ in range(args.repeat):
            res = batch.simulate(scn, dsg=dsg)
            times.append(res.wall_time_s)
        print(f"  {kind:17s} {1e3 * statistics.median(times):8.2f} ms   broadcasts {int(res.broadcasts.sum())}")

    base = scenario.load(THESIS)
    faulty = scenario.load(THESIS, overrides=["network.loss=0.3", "network.delay_steps=5"])
    t_base = statistics.median(batch.simulate(base).wall_time_s for _ in range(args.repeat))
    t_net = statistics.median(batch.simulate(faulty).wall_time_s for _ in range(args.repeat))
    print(f"\nnetwork model: loss 0.3 + delay 5 steps {1e3 * t_net:.2f} ms against {1e3 * t_base:.2f} ms "
          f"fault-free ({t_net / t_base:.2f}x)")

    print("\nring of N robots, 12 s at 1 ms (estimation_error trigger):")
    for n in (int(s) for s in args.sizes.split(",")):
        scn = scenario.load(THESIS, overrides=ring_team_overrides(n))
        t0 = time.perf_counter()
        dsg = design(scn)
        t_design = time.perf_counter() - t0
        res = batch.simulate(scn, dsg=dsg)
        sps = res.steps_done / res.wall_time_s
        print(f"  N = {n:3d}: {res.wall_time_s:8.3f} s engine, {sps:12.0f} steps/s, design (lambda_M) {t_design:.2f} s")


if __name__ == "__main__":
    main()
