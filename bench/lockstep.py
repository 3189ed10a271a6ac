"""Lockstep runtime figures: ticks/s of the launched thesis scenario (N = 4, 8, 16, ring), secure (the default) and
--insecure, beside a bare Zenoh lockstep loop (plant -> agents -> plant, the same message sizes, no computation) run in the same
session, interleaved, so the runtime's overhead over the transport is a ratio.

A second bare loop also carries the run's broadcasts (estimate-sized messages to each agent's ring
successor on the fraction of ticks the runtime's agents broadcast: `bare_lockstep.py --estimates`), so the
second ratio is the runtime against the transport of all its messages.

    python bench/lockstep.py [--sizes 4,8,16] [--repeat 3] [--duration 3] [--full]

Prints figures; asserts nothing. The machine is shared and noisy: medians of interleaved repeats.
"""

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from common import ROOT, THESIS, ring_team_overrides, free_base  # noqa: E402



def runtime(n, duration, extra=()):
    sets = [f"duration={duration}"] + (ring_team_overrides(n) if n != 4 else [])
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "run"
        cmd = [sys.executable, "-m", "etswarm.app.cli", "launch", str(THESIS), "--out", str(out), "--quiet", "--no-plots",
               "--port", str(free_base(9000, n + 1)), *[a for s in sets for a in ("--set", s)], *extra]
        t0 = time.perf_counter()
        subprocess.run(cmd, check=True, capture_output=True, cwd=ROOT)
        wall = time.perf_counter() - t0
        s = json.loads((out / "summary.json").read_text())
    return s["ticks_per_s"], wall, s["broadcast_ratio"]


def bare(n, ticks, estimates=0.0):
    cmd = [sys.executable, str(Path(__file__).parent / "bare_lockstep.py"), "--n", str(n), "--ticks", str(ticks),
           "--port", str(free_base(9500, n + 1)), "--estimates", str(estimates)]
    out = subprocess.run(cmd, check=True, capture_output=True, text=True, cwd=ROOT).stdout
    return float(out.strip().split()[-2])


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", default="4,8,16")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--duration", type=float, default=3.0, help="simulated seconds per launched run (1 ms steps)")
    ap.add_argument("--full", action="store_true", help="also time one full 12 s thesis run (N = 4)")
    args = ap.parse_args()
    os.environ.setdefault("RERUN_ANALYTICS", "0")
    print(f"machine: {os.cpu_count()} cores; medians of {args.repeat} interleaved repeats; the runtime secure (TLS "
          "and access control, the default) unless said")
    t0 = time.perf_counter()
    from etswarm.wire import acl, credentials  # noqa: E402

    with tempfile.TemporaryDirectory() as tmp:
        t1 = time.perf_counter()
        credentials.issue(Path(tmp) / "c", acl.roles(4))
        t2 = time.perf_counter()
    print(f"issuing a run's identities (N = 4: 6 certificates): {1e3 * (t2 - t1):.0f} ms, "
          f"{1e3 * (t1 - t0):.0f} ms more for importing cryptography")
    print(f"{'N':>4} {'runtime ticks/s':>16} {'no rerun':>9} {'insecure':>9} {'secure/ins.':>11} {'bare ticks/s':>13} "
          f"{'ratio':>6} {'bare+broadcasts':>16} {'ratio':>6} {'rerun cost':>11}")
    for n in (int(s) for s in args.sizes.split(",")):
        rt, nr, ins, bl, be, rates = [], [], [], [], [], []
        for _ in range(args.repeat):
            rt.append(runtime(n, args.duration)[0])
            ticks, _, rate = runtime(n, args.duration, ["--no-rerun"])
            nr.append(ticks)
            rates.append(rate)
            ins.append(runtime(n, args.duration, ["--no-rerun", "--insecure"])[0])
            bl.append(bare(n, int(args.duration * 1000)))
            be.append(bare(n, int(args.duration * 1000), estimates=rate))
        r, q, i, b, e = (statistics.median(v) for v in (rt, nr, ins, bl, be))
        print(f"{n:4d} {r:16.0f} {q:9.0f} {i:9.0f} {q / i:11.2f} {b:13.0f} {i / b:6.2f} {e:16.0f} {i / e:6.2f} "
              f"{100 * (1 - r / q):10.1f}%   (with rerun {', '.join(f'{v:.0f}' for v in rt)}; without "
              f"{', '.join(f'{v:.0f}' for v in nr)}; insecure {', '.join(f'{v:.0f}' for v in ins)};"
              f" bare {', '.join(f'{v:.0f}' for v in bl)}; bare+broadcasts {', '.join(f'{v:.0f}' for v in be)}"
              f" at {100 * statistics.median(rates):.1f} % of agent-ticks; the bare loops are plain TCP, the ratios "
              "against them the insecure runtime's)")
    if args.full:  # the whole command as a user runs it (plots and recording), and without the plots
        for extra, what in (((), "etswarm launch config/thesis.toml"), (("--no-plots",), "the same, --no-plots")):
            with tempfile.TemporaryDirectory() as tmp:
                out = Path(tmp) / "full"
                t0 = time.perf_counter()
                subprocess.run([sys.executable, "-m", "etswarm.app.cli", "launch", str(THESIS), "--out", str(out),
                                "--quiet", "--port", str(free_base(9000, 5)), *extra], check=True, capture_output=True,
                               cwd=ROOT)
                wall = time.perf_counter() - t0
                s = json.loads((out / "summary.json").read_text())
                size = (out / "recording.rrd").stat().st_size / 2**20
            print(f"full thesis run, N = 4, 12 001 ticks ({what}): {s['ticks_per_s']:.0f} ticks/s in the loop, "
                  f"{wall:.1f} s wall for the whole command (imports, start-up, run folder); recording.rrd "
                  f"{size:.1f} MB")


if __name__ == "__main__":
    main()
