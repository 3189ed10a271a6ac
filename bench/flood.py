"""What a compromised robot's flood costs a run: ticks/s of the secure thesis launch (N = 4, lockstep) clean, and while
a peer holding agent 2's identity puts 100 MB payloads on agent 2's own estimate and input keys without pause; with
the largest message each key of the run accepts (etswarm.wire.sizes).

    python bench/flood.py [--repeat 3] [--duration 5]

Prints figures; asserts nothing. The machine is shared and noisy: medians of interleaved repeats.
"""

import argparse
import json
import re
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from common import ROOT, THESIS, free_base  # noqa: E402

from etswarm import scenario  # noqa: E402
from etswarm.wire import credentials, keys, sizes  # noqa: E402

HUGE = 100_000_000  # [bytes]


def flooder(endpoint, folder, run_id, stop, sent):
    """A peer with agent 2's identity that puts 100 MB on robot 2's estimate and input keys until told to stop."""
    import zenoh

    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("listen/endpoints", "[]")
    conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
    conf.insert_json5("transport/link/tls", json.dumps(credentials.tls(folder, "agent-2")))
    session = zenoh.open(conf)
    pubs = [session.declare_publisher(k, congestion_control=zenoh.CongestionControl.BLOCK,
                                      reliability=zenoh.Reliability.RELIABLE)
            for k in (keys.estimate(run_id, 2), keys.input_(run_id, 2))]
    payload = bytes(HUGE)
    while not stop.is_set():
        for p in pubs:
            p.put(payload)
            sent[0] += 1
    session.close()


def run(duration, flood):
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "run"
        run_id = f"flood{int(time.time() * 1000) % 10**8}"
        cmd = [sys.executable, "-m", "etswarm.app.cli", "launch", str(THESIS), "--out", str(out), "--no-plots",
               "--no-rerun", "--quiet", "--run", run_id, "--port", str(free_base(9000, 6)),
               "--set", f"duration={duration}"]
        proc = subprocess.Popen(cmd, stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True, cwd=ROOT)
        stop, sent, worker = threading.Event(), [0], None
        err = []
        for line in proc.stderr:
            err.append(line)
            m = re.search(r"from_file\('([^']+)'\)", line)
            if m and flood:
                cred = Path(m.group(1)).parent.parent
                endpoint = re.search(r"plant on (tls/[0-9.:]+)", "".join(err)).group(1)
                worker = threading.Thread(target=flooder, args=(endpoint, cred / "agent-2", run_id, stop, sent))
                worker.start()
                break
            if m:
                break
        rest = proc.stderr.read()
        proc.wait()
        stop.set()
        if worker is not None:
            worker.join()
        if proc.returncode != 0:
            raise SystemExit(f"launch failed: {''.join(err)}{rest}")
        s = json.loads((out / "summary.json").read_text())
    return s["ticks_per_s"], sent[0], s["complete"]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--duration", type=float, default=5.0, help="simulated seconds per run (1 ms steps)")
    args = ap.parse_args()
    scn = scenario.load(THESIS)
    for mode in ("lockstep", "realtime"):
        b = sizes.of_run(scn, realtime=mode == "realtime")
        print(f"largest message each key of the thesis run accepts ({mode}): estimate {b.estimate} B, state "
              f"{b.state} B, control {b.control} B, input {b.input} B; Zenoh's defragmentation limit: agents "
              f"{b.agent()} B, plant {b.plant()} B")
    clean, flooded, puts = [], [], []
    for _ in range(args.repeat):
        clean.append(run(args.duration, False)[0])
        t, n, complete = run(args.duration, True)
        assert complete
        flooded.append(t)
        puts.append(n)
    c, f = statistics.median(clean), statistics.median(flooded)
    print(f"secure thesis launch, N = 4, {args.duration:g} s: clean {c:.0f} ticks/s; under a 100 MB flood on agent "
          f"2's own keys {f:.0f} ticks/s ({f / c:.2f} of clean; {statistics.median(puts):.0f} puts of 100 MB in a run, "
          f"each dropped by Zenoh before reassembly); runs: clean {', '.join(f'{v:.0f}' for v in clean)}, flooded "
          f"{', '.join(f'{v:.0f}' for v in flooded)}")


if __name__ == "__main__":
    main()
