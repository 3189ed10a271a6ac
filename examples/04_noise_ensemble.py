"""Measurement noise changes what the triggers do: the thesis scenario over seeds, with 95 % intervals.

    python examples/04_noise_ensemble.py [SEEDS] [DURATION_S]
"""

import sys

import etswarm

seeds = int(sys.argv[1]) if len(sys.argv) > 1 else 8
duration = float(sys.argv[2]) if len(sys.argv) > 2 else 4.0
scn = etswarm.load("thesis", duration=duration, noise={"position_std": 0.01})  # 1 cm on each own position
table = etswarm.ensemble(scn, seeds)
for name in ("broadcasts", "final_estimation_error"):
    f = table.summary["figures"][name]
    print(f"{name}: mean {f['mean']:.4g}, 95 % interval [{f['ci95'][0]:.4g}, {f['ci95'][1]:.4g}] over {f['n']} seeds")
