"""Sweep the estimation-error trigger's sigma: fewer messages against a larger error (thesis ch. 4).

    python examples/03_sweep.py [DURATION_S]
"""

import sys

import etswarm

duration = float(sys.argv[1]) if len(sys.argv) > 1 else 6.0
scn = etswarm.load("thesis", duration=duration)
table = etswarm.sweep(scn, {"trigger.sigma": "0.1:0.9:9"})
print(table)
best = table.summary["best"]
print(f"best point (fewest broadcasts within {table.summary['budget_words']}): "
      f"sigma = {table[best]['trigger.sigma']}" if best is not None else "no converged point")
ratio = table["broadcast_ratio"]
assert ratio[0] >= ratio[-1]  # a larger sigma: a higher threshold, fewer broadcasts
