"""Runs across hosts (etswarm.app.hosts, network namespaces joined by a bridge) against loopback: lockstep ticks/s
on loopback and on 1, 2 and 4 hosts, and realtime one-way latency per link.

    python bench/hosts.py [--repeat 3] [--duration 3]

Needs root or CAP_NET_ADMIN. Prints figures; asserts nothing. The machine is shared and noisy: medians of
interleaved repeats.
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
from common import ROOT, THESIS  # noqa: E402

REALTIME = ROOT / "config" / "thesis-realtime.toml"


def run(config, duration, *extra):
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "run"
        cmd = [sys.executable, "-m", "etswarm.app.cli", "launch", str(config), "--out", str(out), "--quiet", "--no-plots",
               "--no-rerun", "--set", f"duration={duration}", *extra]
        subprocess.run(cmd, check=True, capture_output=True, cwd=ROOT)
        return json.loads((out / "summary.json").read_text())


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--duration", type=float, default=3.0, help="simulated seconds per lockstep run")
    args = ap.parse_args()
    os.environ.setdefault("RERUN_ANALYTICS", "0")
    layouts = [("loopback", ()), ("1 host", ("--hosts", "1")), ("2 hosts", ("--hosts", "2")),
               ("4 hosts", ("--hosts", "4"))]
    ticks = {name: [] for name, _ in layouts}
    for _ in range(args.repeat):
        for name, extra in layouts:
            ticks[name].append(run(THESIS, args.duration, *extra)["ticks_per_s"])
    print(f"machine: {os.cpu_count()} cores; lockstep thesis run (N = 4), medians of {args.repeat} interleaved repeats "
          "(the plant on a host of its own with --hosts)")
    base = statistics.median(ticks["loopback"])
    for name, _ in layouts:
        m = statistics.median(ticks[name])
        print(f"  {name:>8}: {m:6.0f} ticks/s ({m / base:4.2f} of loopback; {', '.join(f'{v:.0f}' for v in ticks[name])})")
    print("realtime, 2 ms steps, 6 s: one-way estimate latency per link [ms], median / p99")
    for name, extra in (("loopback", ()), ("2 hosts", ("--hosts", "2")), ("4 hosts", ("--hosts", "4"))):
        s = run(REALTIME, 6.0, "--mode", "realtime", *extra)
        per = s["latency_ms"]["per_link"]
        cells = ", ".join(f"{k} {v['median']:.3f}/{v['p99']:.2f}" for k, v in sorted(per.items()))
        print(f"  {name:>8}: {cells}; deadline misses {100 * s['deadline_misses']['fraction']:.2f} %")


if __name__ == "__main__":
    main()
