"""The same run as real processes over Zenoh (a plant and one agent per robot), lockstep: the batch engine's
numbers (the same trigger decisions, positions to 1e-9).

    python examples/05_launch.py [DURATION_S]
"""

import sys

import numpy as np

import etswarm

duration = float(sys.argv[1]) if len(sys.argv) > 1 else 2.0
scn = etswarm.load("thesis", duration=duration)
live = etswarm.launch(scn, plots=False, recording=False)  # secure by default: TLS and per-run identities
batch = etswarm.simulate(scn)
print(live)
print(f"largest position difference to the batch engine: {np.abs(live.x - batch.x).max():.2g} m")
print("every trigger decision equal:", np.array_equal(live.fired, batch.fired))
assert np.allclose(live.x, batch.x, atol=1e-9) and np.array_equal(live.fired, batch.fired)
