"""The lockstep runtime's own Python per tick, with the transport taken out.

    python bench/lockstep_inproc.py [--n 4] [--duration 3] [--repeat 3]
    python bench/lockstep_inproc.py --config config/swarm-256.toml --duration 0.02 --repeat 1

The real plant (sim_server.plant.Plant) and the real agents (agent.robot.Robot)
of one run, in one process, their publishers and subscribers joined by a queue
instead of Zenoh: what is left is the runtime's per-tick work (decoding and
checking, the compiled kernels, bookkeeping, encoding), which bench/lockstep.py
sees only mixed with the transport's. Prints microseconds of CPU per tick, the
plant's and the agents' share, and whether the run equals the batch engine.
Asserts nothing; the machine is shared and noisy: the minimum of the repeats.
"""

import argparse
import collections
import os
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))
sys.path.insert(0, os.path.dirname(__file__))

import numpy as np  # noqa: E402
from common import THESIS, ring_team_overrides  # noqa: E402

from etswarm.engine import batch  # noqa: E402
from etswarm import scenario
from etswarm.wire import transport
from etswarm.maths.analysis import design  # noqa: E402


class Queue:
    """Publishers put on it; :meth:`run` hands each message to the subscribers of its key, in order."""

    def __init__(self):
        self.q = collections.deque()
        self.subs = collections.defaultdict(list)
        self.cpu = collections.Counter()  # CPU seconds spent in the callbacks, by key kind

    def publisher(self, session, key):
        return _Publisher(self, key)

    def subscribe(self, session, key, callback):
        self.subs[key].append(callback)

    def run(self):
        clock = time.process_time
        while self.q:
            key, payload = self.q.popleft()
            sample = _Sample(payload)
            for cb in self.subs.get(key, ()):
                t = clock()
                cb(sample)
                self.cpu[key.rsplit("/", 1)[-1]] += clock() - t


class _Publisher:
    class matching_status:  # noqa: N801 - zenoh's attribute name
        matching = True

    def __init__(self, queue, key):
        self.queue, self.key = queue, key

    def put(self, payload):
        self.queue.q.append((self.key, payload))


class _Payload:
    __slots__ = ("b",)

    def __init__(self, b):
        self.b = b

    def to_bytes(self):
        return self.b


class _Sample:
    __slots__ = ("payload",)

    def __init__(self, b):
        self.payload = _Payload(b)


class _Session:
    class info:  # noqa: N801 - zenoh's attribute name
        @staticmethod
        def zid():
            return "bench"

    def liveliness(self):
        return self

    def declare_subscriber(self, *args, **kwargs):
        return None

    def declare_token(self, *args, **kwargs):
        return None


def one_run(n, duration, config=None):
    q = Queue()
    transport.reliable_publisher, transport.subscribe = q.publisher, q.subscribe  # the transport, replaced
    from agent import robot
    from sim_server import plant as plant_mod

    sets = [f"duration={duration}"] + (ring_team_overrides(n) if n != 4 and config is None else [])
    config = THESIS if config is None else config
    scn = scenario.load(config, overrides=sets)
    n = scn.n_robots
    dsg = design(scn)
    plant = plant_mod.Plant(plant_mod.parse_args([str(config), "--run", "bench", "--quiet"]), scn, dsg, None)
    session = _Session()
    plant.open(session)
    agents = []
    for i in range(1, n + 1):
        a = robot.Robot(robot.Options.of(robot.parse_args([str(config), "--id", str(i), "--run", "bench"])), scn, dsg)
        a.local.warm_up()
        a.open(session)
        a.heard = set(a.in_nb)
        agents.append(a)
    for i in range(1, n + 1):
        plant.sup.on_alive(i, True)
    with plant.run.lock:
        plant.run.phase = "init"
        plant.outbox.send("init", 0, plant.run.x, plant.reports.counts)
    c0 = time.process_time()
    q.run()
    cpu = time.process_time() - c0
    done = plant.run.phase == "done"
    res, _, _ = plant.close(complete=done, wall_s=0.0)
    ref = batch.simulate(scn, dsg=dsg)
    equal = bool(res.complete and np.array_equal(res.x, ref.x) and np.array_equal(res.fired, ref.fired))
    per_tick = {k: 1e6 * v / scn.steps for k, v in q.cpu.items()}
    return 1e6 * cpu / scn.steps, per_tick, equal, float(res.fired[1:].mean()), n


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=4)
    ap.add_argument("--duration", type=float, default=3.0, help="simulated seconds (1 ms steps)")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--config", help="a scenario file (its own team; --n is then ignored)")
    args = ap.parse_args()
    runs = [one_run(args.n, args.duration, args.config) for _ in range(args.repeat)]
    args.n = runs[0][4]
    best = min(runs, key=lambda r: r[0])
    total, parts, equal, ratio, _ = best
    print(f"N = {args.n}, {args.duration:g} s: {total:.0f} us of CPU per tick in one process (all runs: "
          f"{', '.join(f'{r[0]:.0f}' for r in runs)}); plant (inputs and its tick) {parts.get('input', 0):.0f}, "
          f"agents (states and their ticks) {parts.get('state', 0):.0f}, estimates {parts.get('estimate', 0):.0f}; "
          f"broadcasts {100 * ratio:.1f} % of robot-steps; equal to the batch engine: {'yes' if equal else 'NO'}")


if __name__ == "__main__":
    main()
