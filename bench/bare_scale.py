"""A bare Zenoh lockstep loop of a big team: the launch's processes, sessions, links and messages, no computation.

    python bench/bare_scale.py [--config swarm-256] [--ticks 100] [--agents-per-process K] [--insecure [--router]]

What a launched lockstep run of the team would do per tick if the agents' and plant's work cost nothing: the
plant (this process) sends each robot a state; a robot, once every in-neighbour's broadcast of the step
before is in, reports to the plant (an input report's size: it carries the robot's estimate of the team)
and broadcasts an estimate-sized message to its out-neighbours (every tick: early in a run every robot's
trigger fires, 99.7 % of robot-steps in `swarm-256`'s first 0.3 s); the plant's next tick waits for every
report. Agent processes of K robots as a launch groups them, each robot its own session on its own port
with its own certificate and access rules (TLS unless ``--insecure``: the run's own keys and rules, from
:mod:`etswarm.wire.acl`), linked to the plant and to its graph neighbours only (each pair once, from the
higher number), gossip off: ``[deployment] peer_links = "graph"``. Start-up: a robot says hello on its
estimate key until the first state; it tells the plant it is ready once it heard every in-neighbour's hello.

``--router``: the same loop with every session (the plant's and each robot's) a client of one Zenoh router,
a process of its own on the port below the plant's: one link a session, every message relayed by the router.
TLS as above (the router has an identity of its own) but no access rules at all: a run would need the
router to enforce them, since its clients hear everything from the router's one link.

Prints ticks/s and the CPU seconds of the plant and the agent processes per tick; asserts nothing. The
ceiling a launched run of the same team can reach on this machine with this transport.
"""

import argparse
import json
import os
import struct
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).parent))

from etswarm import scenario  # noqa: E402
from etswarm.app import procargs  # noqa: E402
from etswarm.maths import graph as graphs  # noqa: E402
from etswarm.wire import acl, credentials, keys, layout, transport  # noqa: E402

HELLO, READY, STOP = b"h", b"r", b"s"
ROUTER = "router"  # the router's identity (--router without --insecure)
MAX_MESSAGE = 1 << 20  # [bytes] Zenoh's defragmentation limit here (the team's messages are a few kB)


def load(args):
    scn = scenario.load(args.config, overrides=args.set)
    a = scn.adjacency != 0
    n = scn.n_robots
    ins = {i + 1: [int(j) + 1 for j in graphs.in_neighbours(scn.adjacency, i)] for i in range(n)}
    # each robot's neighbours either way, as etswarm.app.launch.plan.make_plan links them
    peers = {i + 1: [int(j) + 1 for j in np.flatnonzero(a[i] | a[:, i])] for i in range(n)}
    sizes = (layout.state_layout(scn.dims, len(ins[1])).size, layout.input_layout("input", n, scn.dims).size,
             layout.estimate_layout(n, scn.dims).size)
    return scn, ins, peers, sizes


def padded(size: int, k: int) -> bytes:
    return struct.pack("<i", k) + b"x" * max(0, size - 4)


def secure(args, role):
    """The link scheme and Zenoh TLS settings of ``role``'s session (plain TCP with ``--insecure``)."""
    if args.insecure:
        return "tcp", None
    return "tls", credentials.tls(credentials.role_dir(args.creds, role), role)


def session(args, scn, role, listen, connect):
    scheme, tls = secure(args, role)
    dep = scn.model.deployment
    if args.router:  # a client of the router only: every message goes through it (TLS, no access rules)
        import zenoh

        conf = transport.session_config(procargs.DEFAULT_SESSION, connect=[f"{scheme}/127.0.0.1:{args.port - 1}"],
                                        lease_s=dep.lease_s, keep_alive=dep.keep_alive, tls=tls,
                                        max_message_bytes=MAX_MESSAGE)
        conf.insert_json5("mode", '"client"')
        conf.insert_json5("listen/endpoints", "[]")
        os.environ.setdefault("ZENOH_RUNTIME", transport.RUNTIME)
        return zenoh.open(conf)
    rules = None if args.insecure else acl.for_process(scn, args.run, role)
    return transport.open_session(procargs.DEFAULT_SESSION, listen=[f"{scheme}/127.0.0.1:{p}" for p in listen],
                                  connect=[f"{scheme}/127.0.0.1:{p}" for p in connect], tls=tls,
                                  access_control=rules, lease_s=dep.lease_s, keep_alive=dep.keep_alive,
                                  max_message_bytes=MAX_MESSAGE, gossip_links=False)


def group(args):
    """An agent process of robots ``args.ids``: the robots' side of the loop."""
    scn, ins, peers, (_, input_bytes, est_bytes) = load(args)
    lo, hi = (int(x) for x in args.ids.split("-"))
    lock = threading.Lock()
    done = threading.Event()
    robots = {}
    cpu_first = []  # the process's CPU time at its first state (the loop's start)

    class Robot:
        def __init__(self, r):
            self.r, self.pending, self.started, self.stopped = r, None, False, False
            self.heard = {j: 0 for j in ins[r]}
            self.hello_from = set()
            self.s = session(args, scn, acl.agent_role(r), [args.port + r],
                             [args.port] + [args.port + j for j in peers[r] if j < r])
            self.pub_in = transport.reliable_publisher(self.s, keys.input_(args.run, r))
            self.pub_est = transport.reliable_publisher(self.s, keys.estimate(args.run, r))
            self.subs = [transport.subscribe(self.s, keys.state(args.run, r), self.on_state)]
            for j in ins[r]:
                self.subs.append(transport.subscribe(self.s, keys.estimate(args.run, j),
                                                     lambda sample, j=j: self.on_est(j, sample)))

        def on_state(self, sample):
            data = sample.payload.to_bytes()
            with lock:
                if data == STOP:
                    self.stopped = True
                    if all(x.stopped for x in robots.values()):
                        done.set()
                    return
                if not cpu_first:
                    cpu_first.append(time.process_time())
                self.started = True
                self.pending = struct.unpack_from("<i", data)[0]
                self.advance()

        def on_est(self, j, sample):
            data = sample.payload.to_bytes()
            with lock:
                if data == HELLO:
                    self.hello_from.add(j)
                    return
                self.heard[j] += 1
                if self.pending is not None:
                    self.advance()

        def advance(self):
            k = self.pending
            if any(c < k for c in self.heard.values()):
                return
            self.pending = None
            self.pub_in.put(padded(input_bytes, k))
            self.pub_est.put(padded(est_bytes, k))

    for r in range(lo, hi + 1):
        robots[r] = Robot(r)
    gap = 0.02
    while not done.wait(gap):
        with lock:
            for x in robots.values():
                if not x.started:  # (until the first state: a put before the far side subscribed is lost)
                    x.pub_est.put(HELLO)
                    if len(x.hello_from) == len(x.heard):
                        x.pub_in.put(READY)
        gap = min(0.25, gap * 1.5)
    cpu = time.process_time()
    print(json.dumps({"cpu_s": cpu, "cpu_loop_s": cpu - (cpu_first[0] if cpu_first else cpu)}), flush=True)
    for x in robots.values():
        x.s.close()


def router(args):
    """A Zenoh router on the port below the plant's (``--router``), until its stdin closes."""
    import zenoh

    scheme, tls = secure(args, ROUTER)
    conf = transport.session_config(procargs.DEFAULT_SESSION, listen=[f"{scheme}/127.0.0.1:{args.port - 1}"],
                                    max_message_bytes=MAX_MESSAGE, tls=tls)
    conf.insert_json5("mode", '"router"')
    s = zenoh.open(conf)
    print("up", flush=True)
    sys.stdin.read()
    s.close()
    return 0


def plant(args):
    scn, ins, peers, (state_bytes, _, _) = load(args)
    n = scn.n_robots
    k_per = args.agents_per_process or scn.model.deployment.agents_per_process
    tmp = tempfile.TemporaryDirectory()
    args.run = keys.new_run_id()
    if not args.insecure:
        args.creds = credentials.issue(Path(tmp.name) / "creds", acl.roles(n) + ([ROUTER] if args.router else []))
    hub = None
    if args.router:
        env = {k: v for k, v in os.environ.items() if k != "ZENOH_RUNTIME"}  # (Zenoh's own threads for it)
        sec = ["--insecure"] if args.insecure else ["--creds", str(args.creds)]
        hub = subprocess.Popen([sys.executable, __file__, "--role", "router", "--port", str(args.port), *sec,
                                "--router", "--config", args.config], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                               text=True, env=env)
        assert hub.stdout.readline().strip() == "up"
    s = session(args, scn, acl.PLANT, [args.port], [])
    pubs = {i: transport.reliable_publisher(s, keys.state(args.run, i)) for i in range(1, n + 1)}
    ready, reports = set(), [0]
    all_ready, finished = threading.Event(), threading.Event()
    tick = [0]
    lock = threading.Lock()
    t_first = [0.0]

    def on_input(i, sample):
        data = sample.payload.to_bytes()
        with lock:
            if data == READY:
                ready.add(i)
                if len(ready) == n:
                    all_ready.set()
                return
            reports[0] += 1
            if reports[0] < n:
                return
            reports[0] = 0
            tick[0] += 1
            if tick[0] == args.warmup:
                t_first[0] = time.perf_counter()
                t_first.append(time.process_time())
            if tick[0] >= args.ticks + args.warmup:
                finished.set()
                return
            msg = padded(state_bytes, tick[0])
            for p in pubs.values():
                p.put(msg)

    subs = [transport.subscribe(s, keys.input_(args.run, i), lambda sample, i=i: on_input(i, sample))  # noqa: F841
            for i in range(1, n + 1)]
    cmd_base = [sys.executable, __file__, "--role", "group", "--config", args.config, "--port", str(args.port),
                "--run", args.run, *[a for x in args.set for a in ("--set", x)]]
    cmd_base += ["--insecure"] if args.insecure else ["--creds", str(args.creds)]
    cmd_base += ["--router"] if args.router else []
    t0 = time.perf_counter()
    procs = [subprocess.Popen([*cmd_base, "--ids", f"{lo}-{min(n, lo + k_per - 1)}"], stdout=subprocess.PIPE,
                              text=True) for lo in range(1, n + 1, k_per)]
    if not all_ready.wait(args.timeout):
        print(f"not ready after {args.timeout} s: {n - len(ready)} robots", file=sys.stderr)
        for p in procs:
            p.kill()
        return 1
    t_ready = time.perf_counter() - t0
    with lock:
        msg = padded(state_bytes, 0)
        for p in pubs.values():
            p.put(msg)
    ok = finished.wait(args.timeout)
    if not ok:
        print(f"the loop did not finish in {args.timeout} s (tick {tick[0]})", file=sys.stderr)
        for p in procs:
            p.kill()
        return 1
    wall = time.perf_counter() - t_first[0]
    plant_cpu = time.process_time() - t_first[1]
    agents_cpu = agents_loop = 0.0
    try:
        for p in pubs.values():
            p.put(STOP)
        for p in procs:
            out, _ = p.communicate(timeout=60)
            got = json.loads(out.strip().splitlines()[-1])
            agents_cpu, agents_loop = agents_cpu + got["cpu_s"], agents_loop + got["cpu_loop_s"]
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
        s.close()
        if hub is not None:
            hub.stdin.close()
            hub.wait(30)
    print(json.dumps({"config": args.config, "robots": n, "agent_processes": len(procs), "secure": not args.insecure,
                      "router": args.router, "ready_s": round(t_ready, 2), "ticks": args.ticks,
                      "ticks_per_s": round(args.ticks / wall, 2), "plant_cpu_ms_per_tick":
                      round(plant_cpu / args.ticks * 1e3, 2),
                      "agents_cpu_ms_per_tick": round(agents_loop / (args.ticks + args.warmup) * 1e3, 2),
                      "agents_cpu_s_whole_process": round(agents_cpu, 1)}))
    return 0


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default="swarm-256")
    ap.add_argument("--set", action="append", default=[])
    ap.add_argument("--ticks", type=int, default=100)
    ap.add_argument("--warmup", type=int, default=10, help="ticks before the clock starts")
    ap.add_argument("--agents-per-process", type=int)
    ap.add_argument("--insecure", action="store_true")
    ap.add_argument("--port", type=int)
    ap.add_argument("--timeout", type=float, default=300.0)
    ap.add_argument("--router", action="store_true",
                    help="every session a client of one Zenoh router (its own process), no links between robots; "
                         "TLS (unless --insecure) but no access rules, which would have to be the router's")
    ap.add_argument("--role", default="plant", choices=["plant", "group", "router"])
    ap.add_argument("--ids")
    ap.add_argument("--run")
    ap.add_argument("--creds")
    args = ap.parse_args()
    if args.role == "group":
        return group(args)
    if args.role == "router":
        return router(args)
    if args.port is None:
        from common import free_base

        scn = scenario.load(args.config, overrides=args.set)
        args.port = free_base(23000, scn.n_robots + 2) + 1  # (the router, if any, on the port below)
    return plant(args)


if __name__ == "__main__":
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    sys.exit(main())
