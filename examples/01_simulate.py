"""Run the thesis scenario in the batch engine, look at what came out, and keep it as a run folder.

    python examples/01_simulate.py [OUT_DIR]
"""

import sys

import numpy as np

import etswarm

run = etswarm.simulate("thesis")  # the bundled thesis scenario: 4 robots, 12 s at 1 ms
print(run)
print(f"arrays: t {run.t.shape} [s], x {run.x.shape} [m], estimation_error {run.estimation_error.shape} [m]")
final = run.estimation_error[-1]
print(f"final estimation error per agent [m]: {np.array2string(final, precision=2)}")
print(f"broadcasts per robot: {run.summary['broadcasts']} of {run.t.size} steps; converged: {run.converged}")
folder = run.save(sys.argv[1] if len(sys.argv) > 1 else None)  # summary.json, timeseries.npz, plots/
print(f"run folder: {folder}")
again = etswarm.open_run(folder)
assert np.array_equal(again.x, run.x)
