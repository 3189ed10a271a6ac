"""The thesis's three triggers on the thesis scenario: broadcasts against the final errors (README table).

    python examples/02_compare_triggers.py [DURATION_S]
"""

import sys

import etswarm

duration = float(sys.argv[1]) if len(sys.argv) > 1 else 12.0
print(f"{'trigger':18s} {'broadcasts':>10s} {'ratio':>6s} {'final est. [m]':>15s} {'centroid [m]':>13s} "
      f"{'formation [m]':>14s}")
for kind in ("always", "estimation_error", "lyapunov"):
    run = etswarm.simulate("thesis", trigger=kind, duration=duration)
    s = run.summary
    print(f"{kind:18s} {s['broadcasts_total']:10d} {s['broadcast_ratio']:6.3f} "
          f"{max(s['final']['estimation_error']):15.3g} {s['final']['centroid_error']:13.3g} "
          f"{s['final']['formation_error']:14.3g}")
