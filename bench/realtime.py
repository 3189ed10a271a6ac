"""Realtime-mode figures (docs/guide/launch.md): deadline misses, transport latency, information age and the final errors
against the batch engine at the same step, for the thesis scenario with N = 4, 8, 16 robots (ring).

    python bench/realtime.py [--sizes 4,8,16] [--dts 0.002] [--duration 12] [--repeat 1] [--recording on|off|both]

With ``--recording both`` each repeat runs with and without the rerun recording, interleaved, and the
last lines give the median deadline misses and late inputs of each and their difference.

Each run is a real `etswarm launch --mode realtime` (plant + N agent processes over Zenoh on loopback).
Prints figures; asserts nothing. The machine is shared and noisy: run it on a quiet machine.
"""

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from common import ROOT, ring_team_overrides, free_base  # noqa: E402

from etswarm.engine import batch  # noqa: E402
from etswarm import scenario

REALTIME = ROOT / "config" / "thesis-realtime.toml"


def one(n, dt, duration, record=True):
    sets = [f"duration={duration}", f"dt={dt}"] + (ring_team_overrides(n) if n != 4 else [])
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "run"
        cmd = [sys.executable, "-m", "etswarm.app.cli", "launch", str(REALTIME), "--mode", "realtime", "--out", str(out),
               "--quiet", "--no-plots", *([] if record else ["--no-rerun"]), "--port", str(free_base(9000, n + 1)),
               *[a for s in sets for a in ("--set", s)]]
        subprocess.run(cmd, check=True, capture_output=True, cwd=ROOT)
        s = json.loads((out / "summary.json").read_text())
    ref = batch.simulate(scenario.load(REALTIME, overrides=sets))
    return s, ref


def _f(v, width, digits):
    return f"{v:{width}.{digits}f}" if v is not None else f"{'-':>{width}}"


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", default="4,8,16")
    ap.add_argument("--dts", default="0.002", help="steps [s] to try, e.g. 0.001,0.002,0.005")
    ap.add_argument("--duration", type=float, default=12.0, help="simulated = wall seconds per run")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--recording", choices=("on", "off", "both"), default="on",
                    help="runs with the rerun recording (on, as a launch does), without it, or both interleaved")
    args = ap.parse_args()
    os.environ.setdefault("RERUN_ANALYTICS", "0")
    print(f"machine: {os.cpu_count()} cores; {args.duration:g} s runs of the thesis scenario (ring, both tasks, "
          "estimation_error trigger)")
    modes = {"on": [True], "off": [False], "both": [True, False]}[args.recording]
    tally = {}
    print(f"{'N':>3} {'dt ms':>5} {'rec':>3} {'misses':>8} {'worst ms':>8} {'lat med':>7} {'p99':>6} {'max':>6} "
          f"{'age med':>7} {'p99':>6} {'late in':>7} {'final est rt/batch':>18} {'centroid':>8} {'formation':>9}")
    for n in (int(v) for v in args.sizes.split(",")):
        for dt in (float(v) for v in args.dts.split(",")):
            for _, record in ((r, m) for r in range(args.repeat) for m in modes):
                s, ref = one(n, dt, args.duration, record=record)
                rec = "on" if record else "off"
                if not s.get("complete", True):
                    print(f"{n:3d} {dt * 1e3:5.1f}  run incomplete: {s.get('error', '?')}")
                    continue
                dm, lat, age = s["deadline_misses"], s["latency_ms"], s["information_age_ms"]
                fin = s["final"]
                ratios = (max(fin["estimation_error"]) / float(ref.estimation_error[-1].max()),
                          fin["centroid_error"] / float(ref.centroid_error[-1]),
                          fin["formation_error"] / float(ref.formation_error[-1]))
                late = s["late_inputs"] / (n * ref.scenario.steps)
                tally.setdefault((n, dt, rec), []).append((100 * dm["fraction"], 100 * late))
                print(f"{n:3d} {dt * 1e3:5.1f} {rec:>3} {100 * dm['fraction']:7.2f}% {_f(dm['worst_late_ms'], 8, 2)} "
                      f"{_f(lat['median'], 7, 3)} {_f(lat['p99'], 6, 2)} {_f(lat['max'], 6, 1)} "
                      f"{_f(age['median'], 7, 2)} {_f(age['p99'], 6, 1)} "
                      f"{100 * late:6.2f}% {ratios[0]:18.2f} {ratios[1]:8.2f} {ratios[2]:9.2f}")
    print("misses: steps whose work ended after the next step was due; lat: one-way estimate latency [ms]; "
          "age: age of the neighbour values used [ms]; late in: inputs that missed their step; "
          "final errors as realtime / batch at the same dt")
    for (n, dt, rec), v in sorted(tally.items()):
        if rec == "on" and (n, dt, "off") in tally:
            on = [statistics.median(c) for c in zip(*v)]
            off = [statistics.median(c) for c in zip(*tally[(n, dt, "off")])]
            print(f"N = {n}, dt = {dt * 1e3:g} ms, medians: misses {on[0]:.2f} % with the recording, {off[0]:.2f} % "
                  f"without ({on[0] - off[0]:+.2f} pp); late inputs {on[1]:.2f} % and {off[1]:.2f} % "
                  f"({on[1] - off[1]:+.2f} pp)")


if __name__ == "__main__":
    main()
