"""Hostile input: the real receive paths of the agent (agent.robot.Robot) and the plant (sim_server.plant.Plant),
in process behind fake ports, fed random and mutated messages.

Every mutation here is invalid by construction (a field set outside what the run allows, garbage, a replay of
a message already delivered), so the run must come out bit for bit as without it, each one counted once as a
rejection, and no exception may escape a handler.
"""

import collections
import random

import msgpack
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from etswarm.engine import batch
from etswarm.wire import schema as wire
from etswarm.maths.analysis import design
from agent import robot as robot_mod
from sim_server import plant as plant_mod

from conftest import THESIS, short_thesis


class Bus:
    """The fake transport: every put goes on one queue; :meth:`pump` delivers in order."""

    def __init__(self):
        self.q = collections.deque()
        self.captured = collections.defaultdict(list)  # (kind, robot) -> payloads already delivered

    def pump(self, net, on_each=None):
        while self.q:
            kind, robot, payload = self.q.popleft()
            net.deliver(kind, robot, payload)
            self.captured[(kind, robot)].append(payload)
            if on_each is not None:
                on_each()


class PlantPort:
    def __init__(self, bus):
        self.bus = bus

    def put_state(self, i, payload):
        self.bus.q.append(("state", i + 1, payload))

    def put_control(self, payload):
        self.bus.q.append(("control", 0, payload))

    def reaches(self, i):
        return True


class AgentPort:
    def __init__(self, bus, rid):
        self.bus, self.rid = bus, rid

    def put_estimate(self, payload):
        self.bus.q.append(("estimate", self.rid, payload))

    def put_input(self, payload):
        self.bus.q.append(("input", self.rid, payload))

    def reaches_plant(self):
        return True


class Net:
    """A plant and N agents of one run, joined by a :class:`Bus`."""

    def __init__(self, scn):
        self.scn, self.bus = scn, Bus()
        dsg = design(scn)
        args = plant_mod.parse_args([str(THESIS), "--run", "fuzz", "--quiet"])
        self.plant = plant_mod.Plant(plant_mod.Options.of(args), scn, dsg, port=PlantPort(self.bus))
        self.robots = []
        for i in range(1, scn.n_robots + 1):
            a = robot_mod.parse_args([str(THESIS), "--id", str(i), "--run", "fuzz"])
            r = robot_mod.Robot(robot_mod.Options.of(a), scn, dsg, port=AgentPort(self.bus, i))
            r.heard = set(r.in_nb)
            self.robots.append(r)
        self.listeners = {j: [r for r in self.robots if j in r.in_nb] for j in range(1, scn.n_robots + 1)}

    def deliver(self, kind, robot, payload):
        if kind == "state":
            self.robots[robot - 1].on_state(payload)
        elif kind == "input":
            self.plant.on_input(robot, payload)
        elif kind == "estimate":
            for r in self.listeners[robot]:
                r.on_estimate(robot, payload)
        else:
            for r in self.robots:
                r.on_control(payload)

    def start(self):
        for r in range(1, self.scn.n_robots + 1):
            with self.plant.run.lock:
                self.plant.sup.on_alive(r, True)
        self.plant.start()

    def rejected(self) -> int:
        return sum(self.plant.intake.rejected.values()) + sum(sum(r.rejected.values()) for r in self.robots)

    def result(self):
        res, _, _ = self.plant.close(complete=True, wall_s=1.0)
        return res


# ----------------------------------------------------------------------------- invalid messages, by construction


def mutate(rng: random.Random, kind: str, robot: int, captured: bytes, scn) -> tuple[str, int, bytes]:
    """An invalid variant of a message already delivered on (kind, robot): where to send it and its bytes."""
    k_max = scn.steps
    body = msgpack.unpackb(captured, raw=False)
    choice = rng.randrange(14)
    if choice == 0:  # garbage
        return kind, robot, bytes(rng.randrange(256) for _ in range(rng.randrange(0, 300)))
    if choice == 1:  # cut short
        return kind, robot, captured[:rng.randrange(len(captured))]
    if choice == 2:  # replayed as it was (already delivered: stale or duplicate)
        return kind, robot, captured
    if choice == 3:
        body["v"] = rng.choice([0, 2, 99, "1", None])
    elif choice == 4:
        body["kind"] = rng.choice(["nonsense", "", 7, "estimatee"])
    elif choice == 5:  # another sender than the key's owner
        body["from"] = rng.choice([x for x in range(-3, scn.n_robots + 4) if x != body["from"]])
    elif choice == 6:
        body["step"] = rng.choice([-1, -10**12, k_max + 1, 10**12, 2**63 - 1])
    elif choice == 7:  # a seq out of order: far ahead, or negative
        body["seq"] = rng.choice([body["seq"] + rng.randrange(3, 10**6), body["seq"] + 10**9, -1, -(10**12)])
    elif choice == 8:  # a value that is not finite
        name = rng.choice(list(body.get("arrays") or {"x": 0}))
        spec = (body.get("arrays") or {}).get(name)
        if spec is None:
            return kind, robot, b"\x80"
        a = np.frombuffer(spec["data"], dtype="<f8").copy()
        a[rng.randrange(a.size)] = rng.choice([np.nan, np.inf, -np.inf])
        spec["data"] = a.tobytes()
    elif choice == 9:  # the wrong shape
        name = rng.choice(list(body.get("arrays") or {"x": 0}))
        spec = (body.get("arrays") or {}).get(name)
        if spec is None:
            return kind, robot, b"\x90"
        spec["shape"] = [1 + rng.randrange(7), 1 + rng.randrange(5)]
        spec["data"] = bytes(8 * spec["shape"][0] * spec["shape"][1])
    elif choice == 10:  # a field of the wrong type
        body[rng.choice(["from", "step", "seq"])] = rng.choice(["x", 1.5, None, [1], {"a": 1}])
    elif choice == 11:  # meta values out of range
        meta = body.setdefault("meta", {})
        if kind == "input":
            meta["count"] = rng.choice([-1, 10**9, "many"])
        elif kind == "state":
            meta["counts"] = [10**9] * (1 + rng.randrange(3))
        else:
            meta["t"] = rng.choice([float("nan"), "now", -1e300])
            body["seq"] = body["seq"] + 10**6  # (and out of order: the message is never accepted)
    elif choice == 12 and kind != "state":  # sent on another robot's key (the sender stays itself: a mismatch)
        other = rng.choice([r for r in range(1, scn.n_robots + 1) if r != robot])
        return kind, other, captured
    elif choice == 12:  # (a plant message names no receiver: moved to another key it would be a forgery that
        return kind, robot, captured[:-1]  # only the transport can refuse, docs/guide/launch.md "Trust"; cut it short instead)
    else:  # a control message that is not the plant's stop
        bad = rng.choice([wire.encode("stop", 3, 0, 0, reason="forged"), wire.encode("state", 0, 0, 0),
                          wire.encode("stop", 0, 0, 0, reason="x" * 600), b"\xc1"])
        return "control", 0, bad
    return kind, robot, msgpack.packb(body, use_bin_type=True)


def test_thousands_of_hostile_messages_leave_the_run_bit_identical():
    scn = short_thesis(0.25)
    net = Net(scn)
    rng = random.Random(1234)
    sent, receivers = [0], [0]

    def inject():
        if not net.bus.captured or not all(r.started.is_set() for r in net.robots):
            return
        for _ in range(rng.randrange(0, 4)):
            (kind, robot), payloads = rng.choice(list(net.bus.captured.items()))
            if kind == "control":
                continue
            where, who, bad = mutate(rng, kind, robot, rng.choice(payloads[-20:]), scn)
            if where == "estimate" and not net.listeners[who]:
                continue
            net.deliver(where, who, bad)
            sent[0] += 1
            receivers[0] += {"estimate": len(net.listeners.get(who, ())), "control": scn.n_robots}.get(where, 1)

    net.start()
    net.bus.pump(net, on_each=inject)
    assert net.plant.run.phase == "done", net.plant.run.error  # every tick done, every final report in
    res = net.result()
    ref = batch.simulate(scn)
    np.testing.assert_array_equal(res.x, ref.x)
    np.testing.assert_array_equal(res.fired, ref.fired)
    np.testing.assert_array_equal(res.estimation_error, ref.estimation_error)
    assert sent[0] > 1500
    assert [(r.exit_code, r.exit_reason) for r in net.robots] == [(0, None)] * 4  # ended by the run, not a forgery
    # every hostile message was dropped and counted once by each process it reached (a control message reaches
    # every agent, an estimate every listener of its key), and nothing legitimate was
    assert net.rejected() == receivers[0]


@pytest.fixture(scope="module")
def running():
    """A run stopped half way: its handlers get one message at a time."""
    scn = short_thesis(0.1)
    net = Net(scn)
    net.start()
    n = 0
    while net.bus.q and n < 4 * 40:
        kind, robot, payload = net.bus.q.popleft()
        net.deliver(kind, robot, payload)
        net.bus.captured[(kind, robot)].append(payload)
        n += 1
    return net


def _handlers(net):
    r = net.robots[1]  # robot 2 hears robot 1
    return [lambda p: r.on_state(p), lambda p: r.on_estimate(1, p), lambda p: r.on_control(p),
            lambda p: net.plant.on_input(2, p)]


def _snapshot(net):
    robots = tuple((r.step, tuple(r.inbox.last_seq.items()), r.plant_inbox.last_step, r.local.xhat.tobytes(),
                    r.finished.is_set()) for r in net.robots)
    return robots, net.plant.run.step, net.plant.reports.counts.tobytes(), dict(net.plant.reports.got)


@settings(max_examples=600, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(payload=st.binary(max_size=400), which=st.integers(0, 3))
def test_random_bytes_are_rejected_and_counted_by_every_handler(running, payload, which):
    before, counted = _snapshot(running), running.rejected()
    _handlers(running)[which](payload)
    assert running.rejected() == counted + 1
    assert _snapshot(running) == before


@settings(max_examples=1500, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(seed=st.integers(0, 2**32 - 1))
def test_mutated_real_messages_change_nothing_and_are_counted(running, seed):
    rng = random.Random(seed)
    key = rng.choice(sorted(running.bus.captured))
    where, who, bad = mutate(rng, key[0], key[1], rng.choice(running.bus.captured[key]), running.scn)
    receivers = {"estimate": len(running.listeners.get(who, ())), "control": running.scn.n_robots}.get(where, 1)
    before, counted = _snapshot(running), running.rejected()
    running.deliver(where, who, bad)  # to whoever listens on that key, as the transport would
    assert running.rejected() == counted + receivers
    assert _snapshot(running) == before


def test_every_message_of_a_run_is_within_its_keys_bound():
    """The bounds (etswarm.wire.sizes) hold every message a real run sends, on every key."""
    from etswarm.wire import sizes

    scn = short_thesis(0.05)
    net = Net(scn)
    net.start()
    net.bus.pump(net)
    assert net.plant.run.phase == "done", net.plant.run.error
    bound = sizes.of_run(scn, realtime=False)
    limit = {"state": bound.state, "estimate": bound.estimate, "input": bound.input, "control": bound.control}
    seen = collections.Counter()
    for (kind, _), payloads in net.bus.captured.items():
        for p in payloads:
            assert len(p) <= limit[kind], (kind, len(p), limit[kind])
            seen[kind] = max(seen[kind], len(p))
    assert set(seen) >= {"state", "estimate", "input"}
    assert net.rejected() == 0


def test_a_message_longer_than_its_keys_bound_is_refused_before_it_is_decoded(running, monkeypatch):
    """Well-formed messages that would be taken if they were read, made longer than the run can send: each
    handler refuses them as ``oversize``, counted on the robot whose key carried them, without decoding."""
    from etswarm.wire import sizes

    net = running
    r = net.robots[1]  # robot 2: hears robot 1
    bound = sizes.of_run(net.scn, realtime=False)
    pad = "x" * 4000  # a meta value nobody reads: the message stays valid, and longer than any of the run's
    nxt = r.inbox.heard(1)
    estimate = wire.encode("estimate", 1, r.step + 1, nxt, {"xhat": np.zeros((4, 2))}, pad=pad)
    stop = wire.encode("stop", 0, 0, 0, reason="over", pad=pad)
    report = wire.encode("status", 2, 0, 0, rejected={}, pad=pad * 2)
    assert min(len(estimate) - bound.estimate, len(stop) - bound.control, len(report) - bound.input) > 0

    def no_decoding(*a, **k):
        raise AssertionError("decoded")

    monkeypatch.setattr(wire, "decode", no_decoding)
    before = _snapshot(net)
    r.on_estimate(1, estimate)
    r.on_control(stop)
    r.on_state(stop)
    net.plant.on_input(2, report)
    assert r.rejected[1, "oversize"] == 1 and r.rejected["plant", "oversize"] == 2
    assert net.plant.intake.rejected_from[2, "oversize"] == 1
    assert _snapshot(net) == before
