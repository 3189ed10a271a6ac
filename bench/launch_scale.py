"""Launched big teams: what a run of N robots costs over Zenoh with K agents a process, links by gossip mesh or
along the graph (docs/guide/big-teams.md, "Zenoh at scale").

For each case it launches ``swarm-64`` (or ``swarm-256``, or the swarm-64 team cut to N robots) for a short
duration and prints: the agent processes, the TCP links the run's processes hold at their peak (counted on
the run's own port block), the time outside the run loop (start-up and the run folder), the lockstep ticks/s and the
whole command's wall time; a realtime case also prints its deadline misses.

    python bench/launch_scale.py [--cases 64:4:graph,64:4:mesh,256:32:graph] [--duration 0.3]
    python bench/launch_scale.py --cases 64:4:graph --mode realtime --duration 3 --set dt=0.01

Prints figures; asserts nothing.
"""

import argparse
import json
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import psutil

sys.path.insert(0, str(Path(__file__).parent))
from common import ROOT, free_base  # noqa: E402



def links_in(base, count) -> int:
    """Established TCP connections whose far end is a listening port of the block (one per link)."""
    n = 0
    for c in psutil.net_connections(kind="tcp"):
        if c.status == psutil.CONN_ESTABLISHED and c.raddr and base <= c.raddr.port < base + count:
            n += 1
    return n


def case(n, k, links, duration, mode, sets):
    config = "swarm-256" if n == 256 else "swarm-64"
    over = [f"duration={duration}", f"deployment.peer_links='{links}'", *sets]
    if n not in (64, 256):
        over += [f"robots.initial_positions={{random = 'uniform', count = {n}, low = -5.0, high = 5.0}}"]
    base = free_base(21000, n + 2)
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "run"
        cmd = [sys.executable, "-m", "etswarm.app.cli", "launch", config, "--out", str(out), "--quiet", "--no-plots",
               "--no-rerun", "--port", str(base), "--agents-per-process", str(k), "--mode", mode,
               *[a for s in over for a in ("--set", s)]]
        peak, done = [0], threading.Event()

        def watch():
            while not done.is_set():
                peak[0] = max(peak[0], links_in(base, n + 2))
                time.sleep(0.5)

        t = threading.Thread(target=watch, daemon=True)
        t0 = time.perf_counter()
        t.start()
        proc = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT)
        wall = time.perf_counter() - t0
        done.set()
        t.join()
        if proc.returncode != 0:
            return {"n": n, "k": k, "links": links, "error": proc.stderr.strip().splitlines()[-1:]}
        s = json.loads((out / "summary.json").read_text())
    row = {"n": n, "k": k, "links": links, "mode": mode, "processes": -(-n // k), "tcp_links": peak[0],
           "outside_run_s": round(wall - s["wall_time_s"], 1), "ticks_per_s": round(s.get("ticks_per_s") or 0, 1),
           "wall_s": round(wall, 1), "cpu_s_plant": round(s["cpu_s"].get("plant", 0), 1)}
    if mode == "realtime":
        row["deadline_misses"] = s.get("deadline_misses")
        row["steps_done"] = s.get("steps_done")
    return row


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--cases", default="64:4:graph,64:4:mesh,64:1:graph",
                    help="N:K:links, comma separated (links: graph or mesh)")
    ap.add_argument("--duration", type=float, default=0.3)
    ap.add_argument("--mode", default="lockstep")
    ap.add_argument("--set", dest="sets", action="append", default=[])
    a = ap.parse_args()
    print(f"# {time.strftime('%Y-%m-%d')}, {psutil.cpu_count()} cores; duration {a.duration} s, {a.mode}")
    for c in a.cases.split(","):
        n, k, links = c.split(":")
        print(json.dumps(case(int(n), int(k), links, a.duration, a.mode, a.sets)), flush=True)


if __name__ == "__main__":
    main()
