"""A bare Zenoh lockstep loop: plant -> N agents -> plant, the runtime's message sizes, no computation.

    python bench/bare_lockstep.py --n 4 --ticks 3000 [--port 7700] [--mode callback|queue] [--estimates P]

Starts the agent processes itself; prints ticks/s. Used by bench/lockstep.py
as the transport's own figure. It opens its sessions and subscribes as the
runtime does (``transport.open_session``, ``transport.subscribe``: direct callbacks, one
receiving thread), so the ratio is the runtime's own overhead. Messages have
the sizes of the runtime's (its wire layouts for N robots on a ring).

``--estimates P``: each agent also publishes an estimate-sized message on a
fraction P of its ticks (evenly spread) before its input, to its ring
successor, who subscribes to it as an agent subscribes to its in-neighbour
(nobody waits for it): the transport's cost of a run's broadcasts too.
"""

import argparse
import os
import queue
import signal
import subprocess
import sys
import threading
import time

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

from etswarm.wire import layout, transport  # noqa: E402
from etswarm.app import procargs



def sizes(n):
    """Bytes of a state, an input report and an estimate of the runtime for n robots in the plane, on a ring."""
    return (layout.state_layout(2, 1).size, layout.input_layout("input", n, 2).size, layout.estimate_layout(n, 2).size)


def agent(args):
    s = transport.open_session(procargs.DEFAULT_SESSION, listen=[f"tcp/127.0.0.1:{args.port + args.id}"],
                          connect=[f"tcp/127.0.0.1:{args.port}"])
    pub = transport.reliable_publisher(s, f"bare/{args.run}/agent/{args.id}/input")
    _, input_bytes, estimate_bytes = sizes(args.n)
    payload, est = b"x" * input_bytes, b"e" * estimate_bytes
    q = queue.SimpleQueue()
    stop = threading.Event()
    heard = [0]
    owed = [0.0]  # estimates due so far (a fraction P of the ticks), minus those sent
    if args.estimates:
        pub_est = transport.reliable_publisher(s, f"bare/{args.run}/agent/{args.id}/estimate")
        before = (args.id - 2) % args.n + 1  # the ring: robot i hears robot i-1

        def on_estimate(sample):
            sample.payload.to_bytes()  # (what a receiver does with each)
            heard[0] += 1

        sub_est = transport.subscribe(s, f"bare/{args.run}/agent/{before}/estimate", on_estimate)  # noqa: F841

    def tick():
        if args.estimates:
            owed[0] += args.estimates
            if owed[0] >= 1.0:
                owed[0] -= 1.0
                pub_est.put(est)
        pub.put(payload)

    def on_state(sample):
        data = sample.payload.to_bytes()
        if data == b"stop":
            stop.set()
        elif args.mode == "callback":
            tick()
        else:
            q.put(data)

    if args.mode == "channel":
        import zenoh

        sub = s.declare_subscriber(f"bare/{args.run}/plant/{args.id}/state", zenoh.handlers.FifoChannel(256))
    else:
        sub = transport.subscribe(s, f"bare/{args.run}/plant/{args.id}/state", on_state)  # noqa: F841
    while not transport.has_subscriber(pub):
        time.sleep(0.01)
    tok = s.liveliness().declare_token(f"bare/{args.run}/alive/{args.id}")  # noqa: F841
    while args.mode == "channel":
        data = sub.recv().payload.to_bytes()
        if data == b"stop":
            break
        tick()
    while not stop.is_set() and args.mode != "channel":
        if args.mode == "queue":
            try:
                q.get(timeout=0.2)
            except queue.Empty:
                continue
            tick()
        else:
            stop.wait(0.2)
    if args.estimates:
        print(f"agent {args.id} heard {heard[0]} estimates", file=sys.stderr)
    s.close()


def plant(args):
    s = transport.open_session(procargs.DEFAULT_SESSION, listen=[f"tcp/127.0.0.1:{args.port}"])
    pubs = [transport.reliable_publisher(s, f"bare/{args.run}/plant/{i}/state") for i in range(1, args.n + 1)]
    lock = threading.Lock()
    got = [0]
    done = threading.Event()
    alive = set()

    def on_input(sample):
        with lock:
            got[0] += 1
            if got[0] == args.n:
                done.set()

    def on_alive(sample):
        alive.add(str(sample.key_expr))

    if args.mode == "channel":
        import zenoh

        sub = s.declare_subscriber(f"bare/{args.run}/agent/*/input", zenoh.handlers.FifoChannel(256))
    else:
        sub = transport.subscribe(s, f"bare/{args.run}/agent/*/input", on_input)  # noqa: F841
    lsub = s.liveliness().declare_subscriber(f"bare/{args.run}/alive/*", on_alive, history=True)  # noqa: F841
    env = dict(os.environ)
    procs = [subprocess.Popen([sys.executable, __file__, "--role", "agent", "--id", str(i), "--port", str(args.port),
                               "--run", args.run, "--mode", args.mode, "--estimates", str(args.estimates)], env=env)
             for i in range(1, args.n + 1)]
    try:
        while len(alive) < args.n or not all(transport.has_subscriber(p) for p in pubs):
            time.sleep(0.01)
        payload = b"s" * sizes(args.n)[0]
        c0 = time.process_time()
        t0 = time.perf_counter()
        for _ in range(args.ticks):
            done.clear()
            with lock:
                got[0] = 0
            for p in pubs:
                p.put(payload)
            if args.mode == "channel":
                for _ in range(args.n):
                    sub.recv()
            elif not done.wait(10):
                raise SystemExit("bare loop stalled")
        el = time.perf_counter() - t0
        cpu = time.process_time() - c0
        est = f", estimates on {100 * args.estimates:.1f} % of agent-ticks" if args.estimates else ""
        print(f"bare lockstep N={args.n} mode={args.mode}{est}: plant CPU {1e6 * cpu / args.ticks:.0f} us/tick; "
              f"{args.ticks / el:.0f} ticks/s")
        for p in pubs:
            p.put(b"stop")
    finally:
        for p in procs:
            try:
                p.wait(5)
            except subprocess.TimeoutExpired:
                p.send_signal(signal.SIGKILL)
        s.close()
    return args.ticks / el


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--role", default="plant")
    ap.add_argument("--n", type=int, default=4)
    ap.add_argument("--id", type=int, default=0)
    ap.add_argument("--ticks", type=int, default=3000)
    ap.add_argument("--port", type=int, default=7700)
    ap.add_argument("--run", default=f"b{os.getpid()}")
    ap.add_argument("--mode", default="callback", choices=["callback", "queue", "channel"])
    ap.add_argument("--estimates", type=float, default=0.0, help="fraction of agent-ticks with a broadcast (0..1)")
    args = ap.parse_args(argv)
    if not 0.0 <= args.estimates <= 1.0:
        ap.error(f"--estimates {args.estimates}: a fraction of the ticks, 0..1")
    return agent(args) if args.role == "agent" else plant(args)


if __name__ == "__main__":
    main()
