"""Fault detection figures (etswarm.maths.detection): how long each agent takes to isolate a faulty robot, per
trigger kind, on the thesis ring and on a graph with fan-out, and the false alarms with measurement noise.

    python bench/detection.py [--seeds 5]

The fault: robot 3's actuators add (0.3, -0.2) m/s from t = 6 s (config/fdi-bias.toml). Prints figures;
asserts nothing. The numbers are simulated time, the same on every machine.
"""

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from common import ROOT  # noqa: E402

from etswarm.engine import batch  # noqa: E402
from etswarm.maths import detection
from etswarm import scenario

FDI = ROOT / "config" / "fdi-bias.toml"
FAN_OUT = 'graph={kind = "edges", edges = [[1, 2], [1, 3], [1, 4], [2, 1], [3, 2], [4, 3]]}'
KINDS = ("always", "periodic", "estimation_error", "lyapunov")


def one(trigger, sets):
    scn = scenario.load(FDI, trigger=trigger, overrides=list(sets))
    res = batch.simulate(scn)
    return detection.summary(res.alarm, scn.dt, scn.actuator, scn.steps), float(res.counts.sum()) / (
        scn.n_robots * (scn.steps + 1))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=5, help="seeds of the noisy runs")
    args = ap.parse_args()
    print("detection delay of each agent after robot 3's bias starts [s] (the team: the slowest agent)")
    print(f"{'graph':>8} {'trigger':>17} {'broadcasts':>10} {'agent 1':>8} {'agent 2':>8} {'agent 3':>8} "
          f"{'agent 4':>8} {'team':>6} {'false':>6}")
    for graph, sets in (("ring", ()), ("fan-out", (FAN_OUT,))):
        for kind in KINDS:
            d, ratio = one(kind, sets)
            delays = d["faults"][0]["delay_s"]
            cells = " ".join(f"{delays[str(i)]:8.3f}" if delays[str(i)] is not None else f"{'never':>8}"
                             for i in range(1, 5))
            team = d["detection_delay_s"]
            print(f"{graph:>8} {kind:>17} {100 * ratio:9.1f}% {cells} "
                  f"{team if team is None else f'{team:6.3f}'} {d['false_alarms']:6d}")
    print(f"\nwith measurement noise (estimation_error trigger, ring, {args.seeds} seeds): false alarms per run and "
          "the team's delay [s]")
    print(f"{'noise m':>8} {'floor m':>8} {'persist.':>8} {'false/run':>10} {'delay':>7}")
    for std, floor, persistence in ((0.02, 0.025, 20), (0.02, 0.01, 5), (0.02, 0.02, 5), (0.02, 0.03, 5),
                                    (0.02, 0.04, 5)):
        fa, dl = [], []
        for seed in range(args.seeds):
            d, _ = one("estimation_error", (f"seed={seed}", f"noise.position_std={std}",
                                            f"detection.persistence={persistence}",
                                            f"detection.threshold={{initial = 1.5, decay = 1.0, floor = {floor}}}"))
            fa.append(d["false_alarms"])
            dl.append(d["detection_delay_s"] if d["detection_delay_s"] is not None else np.nan)
        print(f"{std:8.3f} {floor:8.3f} {persistence:8d} {np.mean(fa):10.1f} {np.nanmedian(dl):7.3f}")


if __name__ == "__main__":
    main()
