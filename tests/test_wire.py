"""The wire decoder rejects every kind of bad message (docs/reference/rejections.md) and names why."""

import msgpack
import numpy as np
import pytest

from etswarm.wire import schema as wire
from etswarm.wire import layout as layouts, transport
from etswarm.wire.inbox import EstimateInbox
from etswarm.wire.schema import WireError


def _estimate(sender=1, seq=0, xhat=None, **kw):
    xhat = np.zeros((4, 2)) if xhat is None else xhat
    return wire.encode("estimate", sender, 5, seq, {"xhat": xhat}, **kw)


def test_round_trip_keeps_every_field_and_bit():
    a = np.random.default_rng(0).normal(size=(4, 2))
    msg = wire.decode(wire.encode("input", 3, 17, 9, {"xhat": a, "u": a[0]}, count=5, fired=True))
    assert (msg.kind, msg.sender, msg.step, msg.seq) == ("input", 3, 17, 9)
    assert msg.meta == {"count": 5, "fired": True}
    np.testing.assert_array_equal(msg.arrays["xhat"], a)
    assert msg.arrays["u"].shape == (2,)


@pytest.mark.parametrize("payload,reason", [
    (b"\xc1\xc1garbage", "malformed"),
    (msgpack.packb([1, 2, 3]), "malformed"),
    (msgpack.packb({"v": 99, "kind": "estimate", "from": 1, "step": 0, "seq": 0}), "version"),
    (msgpack.packb({"v": 1, "kind": "nonsense", "from": 1, "step": 0, "seq": 0}), "kind"),
    (msgpack.packb({"v": 1, "kind": "estimate", "from": "one", "step": 0, "seq": 0}), "malformed"),
    (msgpack.packb({"v": 1, "kind": "estimate", "from": 1, "step": 0, "seq": 0,
                    "arrays": {"xhat": {"shape": [4, 2], "data": b"\x00" * 24}}}), "shape"),
    (msgpack.packb({"v": 1, "kind": "estimate", "from": 1, "step": 0, "seq": 0,
                    "arrays": {"xhat": {"shape": [-1], "data": b""}}}), "malformed"),
])
def test_decode_rejects(payload, reason):
    with pytest.raises(WireError) as exc:
        wire.decode(payload)
    assert exc.value.reason == reason


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_arrays_are_rejected(bad):
    a = np.zeros((4, 2))
    a[2, 1] = bad
    with pytest.raises(WireError) as exc:
        wire.decode(_estimate(xhat=a))
    assert exc.value.reason == "nonfinite"


def test_huge_finite_values_pass_though_their_sum_overflows():
    a = np.zeros((4, 2))
    a[0] = 1.5e308  # the sum is inf: the check must then look at each value
    m = wire.decode(_estimate(xhat=a))
    assert np.array_equal(m.arrays["xhat"], a)
    a[3, 1] = np.nan  # ... and still finds the one that is not finite
    with pytest.raises(WireError) as exc:
        wire.decode(_estimate(xhat=a))
    assert exc.value.reason == "nonfinite"


def test_arrays_round_trip_whatever_their_layout():
    a = np.arange(8.0).reshape(2, 4)
    for view in (a.T, a[:, ::2], np.asfortranarray(a), a.astype(np.float32)):
        m = wire.decode(wire.encode("state", 0, 1, 1, {"x": view}))
        assert m.arrays["x"].dtype == np.float64 and np.array_equal(m.arrays["x"], view)


def test_required_shapes():
    with pytest.raises(WireError) as exc:
        wire.decode(wire.encode("state", 0, 1, 1, {"x": np.zeros(3)}), shapes={"x": (2,)})
    assert exc.value.reason == "shape"
    with pytest.raises(WireError) as exc:
        wire.decode(wire.encode("state", 0, 1, 1), shapes={"x": (2,)})
    assert exc.value.reason == "shape"


def test_inbox_checks_senders_shapes_and_sequence_numbers():
    inbox = EstimateInbox([4], (4, 2), steps=100)  # robot 1 on the ring hears robot 4 only
    assert inbox.accept(4, _estimate(sender=4, seq=0)).seq == 0
    cases = [
        (4, _estimate(sender=3, seq=1), "sender_mismatch"),  # robot 3's message on robot 4's key
        (3, _estimate(sender=3, seq=1), "foreign_sender"),  # robot 3 is not an in-neighbour
        (4, _estimate(sender=4, seq=0), "duplicate"),
        (4, _estimate(sender=4, seq=1, xhat=np.zeros((3, 2))), "shape"),
        (4, wire.encode("state", 4, 0, 5, {"x": np.zeros(2)}), "kind"),
        (4, _estimate(sender=4, seq=3), "gap"),  # seq 1 and 2 never came: never accepted, never waited for
    ]
    for key_sender, payload, reason in cases:
        with pytest.raises(WireError) as exc:
            inbox.accept(key_sender, payload)
        assert exc.value.reason == reason
    assert inbox.accept(4, wire.encode("estimate", 4, 6, 1, {"xhat": np.zeros((4, 2))})).seq == 1
    with pytest.raises(WireError) as exc:
        inbox.accept(4, wire.encode("estimate", 4, 7, 0, {"xhat": np.zeros((4, 2))}))
    assert exc.value.reason == "stale"
    # the rejections did not disturb the sequence: the next one is still accepted
    assert inbox.accept(4, wire.encode("estimate", 4, 9, 2, {"xhat": np.zeros((4, 2))})).seq == 2
    assert inbox.heard(4) == 3


@pytest.mark.parametrize("stamp,seq,step,reason", [
    (101, 1, 100, "out_of_range"),  # after the last step
    (-1, 0, 0, "out_of_range"),  # before the first
    (5, 6, 5, "out_of_range"),  # more broadcasts than steps
    (9, 1, 6, "future"),  # far ahead of the receiver (lockstep: 2 steps at most)
    (5, 1, 5, "stale"),  # a stamp not after the last one accepted
])
def test_inbox_checks_stamps_against_the_run(stamp, seq, step, reason):
    inbox = EstimateInbox([4], (4, 2), steps=100, ahead=2)
    inbox.accept(4, _estimate(sender=4, seq=0), 5)  # stamped 5
    with pytest.raises(WireError) as exc:
        inbox.accept(4, wire.encode("estimate", 4, stamp, seq, {"xhat": np.zeros((4, 2))}), step)
    assert exc.value.reason == reason
    assert inbox.heard(4) == 1


def test_direct_subscriber_callbacks_arrive_in_order_off_the_main_thread(caplog):
    """transport.subscribe on real loopback sessions: every sample, in order, on Zenoh's receiving thread (not the
    caller's), and a callback that raises is logged while the next samples still arrive."""
    import threading
    import time

    import e2e

    port = e2e.free_port(2)
    a = transport.open_session(str(e2e.SESSION), listen=[f"tcp/127.0.0.1:{port}"])
    b = transport.open_session(str(e2e.SESSION), listen=[f"tcp/127.0.0.1:{port + 1}"], connect=[f"tcp/127.0.0.1:{port}"])
    got, threads = [], set()

    def on(sample):
        n = int(sample.payload.to_bytes())
        threads.add(threading.get_ident())
        if n == 3:
            raise RuntimeError("boom")
        got.append(n)

    try:
        sub = transport.subscribe(b, "test/direct", on)  # noqa: F841
        pub = transport.reliable_publisher(a, "test/direct")
        deadline = time.monotonic() + 10
        while not transport.has_subscriber(pub) and time.monotonic() < deadline:
            time.sleep(0.01)
        for n in range(200):
            pub.put(str(n).encode())
        while len(got) < 199 and time.monotonic() < deadline:
            time.sleep(0.01)
    finally:
        a.close()
        b.close()
    assert got == [n for n in range(200) if n != 3]
    assert threading.get_ident() not in threads and len(threads) == 1  # one receiving thread (transport.RUNTIME)
    assert any("boom" in r.getMessage() or (r.exc_info and "boom" in str(r.exc_info[1])) for r in caplog.records)


# ----------------------------------------------------------------------------- fixed-width layouts (layouts.Layout)

def _layouts():
    rng = np.random.default_rng(3)
    u, xhat, x = rng.normal(size=2), rng.normal(size=(4, 2)), rng.normal(size=2)
    return [
        (layouts.input_layout("input", 4, 2), (3, 17, 9, u, xhat, 5, True, 2, 0.25, 1.5),
         {"kind": "input", "from": 3, "step": 17, "seq": 9, "arrays": {"u": u, "xhat": xhat},
          "meta": {"count": 5, "fired": True, "missed": 2, "delta_norm": 0.25, "threshold": 1.5}}),
        (layouts.input_layout("init", 4, 2), (1, 0, 0, np.zeros(2), xhat, 0, False, 0, 0.0, 0.0),
         {"kind": "init", "from": 1, "step": 0, "seq": 0, "arrays": {"u": np.zeros(2), "xhat": xhat},
          "meta": {"count": 0, "fired": False, "missed": 0, "delta_norm": 0.0, "threshold": 0.0}}),
        (layouts.state_layout(2, 1), (0, 41, 41, x, [7]), {"kind": "state", "from": 0, "step": 41, "seq": 41,
                                                       "arrays": {"x": x}, "meta": {"counts": [7]}}),
        (layouts.state_layout(2, 3), (0, 2**40, 5, x, (1, 0, 2**33)),
         {"kind": "state", "from": 0, "step": 2**40, "seq": 5, "arrays": {"x": x}, "meta": {"counts": [1, 0, 2**33]}}),
        (layouts.state_layout(2, 0), (0, 3, 3, x, []), {"kind": "state", "from": 0, "step": 3, "seq": 3, "arrays": {"x": x},
                                                  "meta": {"counts": []}}),
        (layouts.state_layout(2, None), (0, 3, 3, x), {"kind": "state", "from": 0, "step": 3, "seq": 3,
                                                     "arrays": {"x": x}}),
        (layouts.estimate_layout(4, 2), (2, 8, 0, xhat), {"kind": "estimate", "from": 2, "step": 8, "seq": 0,
                                                        "arrays": {"xhat": xhat}}),
        (layouts.estimate_layout(4, 2, stamped=True), (2, 8, -1, xhat, 1.7e9),
         {"kind": "estimate", "from": 2, "step": 8, "seq": -1, "arrays": {"xhat": xhat}, "meta": {"t": 1.7e9}}),
    ]


def _plain(body):
    """A decoded msgpack body with its arrays as numpy arrays (to compare)."""
    out = dict(body)
    if "arrays" in out:
        out["arrays"] = {k: np.frombuffer(s["data"], dtype="<f8").reshape(s["shape"]) for k, s in body["arrays"].items()}
    return out


@pytest.mark.parametrize("case", range(8))
def test_a_layout_writes_the_specs_msgpack_map(case):
    """Read back by msgpack itself: the map of docs/guide/launch.md with every field, arrays as raw float64 bytes + shape."""
    layout, values, want = _layouts()[case]
    payload = layout.encode(*values)
    assert len(payload) == layout.size
    body = msgpack.unpackb(payload, raw=False)
    assert body.pop("v") == wire.SCHEMA_VERSION
    got = _plain(body)
    for name, a in want.pop("arrays", {}).items():
        np.testing.assert_array_equal(got["arrays"].pop(name), a)
        assert list(a.shape) == body["arrays"][name]["shape"]
    assert got.pop("arrays", {}) == {}
    assert got == want


@pytest.mark.parametrize("case", range(8))
def test_a_layout_reads_what_decode_reads(case):
    layout, values, _ = _layouts()[case]
    payload = layout.encode(*values)
    full = wire.decode(payload)  # the general decoder, validating everything
    fast = layout.message(layout.match(payload))
    assert (fast.kind, fast.sender, fast.step, fast.seq, fast.meta) == (full.kind, full.sender, full.step, full.seq,
                                                                       full.meta)
    assert fast.arrays.keys() == full.arrays.keys()
    for k in full.arrays:
        assert fast.arrays[k].shape == full.arrays[k].shape and np.array_equal(fast.arrays[k], full.arrays[k])
    via = wire.decode(payload, layouts=(layout,))  # the receivers' call: the fixed-width read
    assert (via.kind, via.step, via.meta) == (full.kind, full.step, full.meta)
    assert all(np.array_equal(via.arrays[k], full.arrays[k]) for k in full.arrays)


def test_a_layout_matches_nothing_but_its_own_valid_messages():
    """Every byte of a message changed in turn: what still matches is exactly what decode() accepts, with the
    same values; everything else falls back to decode(), which accepts it or rejects it with its reason."""
    layout, values, _ = _layouts()[0]
    payload = layout.encode(*values)
    matched = 0
    for pos in range(len(payload)):
        for flip in (0x01, 0x80, 0xFF):
            bad = bytearray(payload)
            bad[pos] ^= flip
            bad = bytes(bad)
            got = layout.match(bad)
            if got is None:
                try:
                    m = wire.decode(bad, layouts=(layout,))
                except WireError:
                    continue
                assert wire.decode(bad).kind == m.kind  # accepted the general way: same answer with or without
                continue
            matched += 1
            full = wire.decode(bad)
            assert list(got[:3]) == [full.sender, full.step, full.seq]
            assert full.meta == layout.message(got).meta
            assert np.array_equal(full.arrays["xhat"], layout.message(got).arrays["xhat"])
    assert matched > 0  # changed values (not fixed bytes) still match
    assert layout.match(payload[:-1]) is None and layout.match(payload + b"\x00") is None
    fired = payload.index(msgpack.packb("fired")) + len(msgpack.packb("fired"))
    assert payload[fired] in (0xC2, 0xC3)
    for byte in (0xC0, 0xC1, 0xC4, 0x01):  # nil, never-used, bin8, fixint: not a bool
        assert layout.match(payload[:fired] + bytes([byte]) + payload[fired + 1:]) is None


def test_a_large_estimate_layout_matches_nothing_but_its_own_valid_messages():
    """64 robots in 3-D (checked by numpy, region by region): every byte of the header and tail changed, and
    values in the array, give exactly what decode() gives."""
    layout = layouts.estimate_layout(64, 3)
    a = np.random.default_rng(1).normal(size=(64, 3))
    payload = layout.encode(7, 20, 5, a)
    start = payload.index(a.tobytes())
    end = start + a.nbytes
    for pos in [*range(start), *range(start, end, 37), *range(end, len(payload))]:
        for flip in (0x01, 0x80, 0xFF):
            bad = bytearray(payload)
            bad[pos] ^= flip
            bad = bytes(bad)
            got = layout.match(bad)
            try:
                full = wire.decode(bad)
            except WireError:
                assert got is None, pos
                continue
            if got is not None:
                assert list(got[:3]) == [full.sender, full.step, full.seq]
                assert np.array_equal(full.arrays["xhat"], layout.message(got).arrays["xhat"])
            elif start <= pos < end:  # a changed value matches, unless it is no longer finite
                assert not np.isfinite(full.arrays["xhat"]).all(), pos
    assert layout.match(payload) is not None


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
@pytest.mark.parametrize("shape", [(4, 2), (64, 3)])  # (the small one checked by a sum, the large by numpy)
def test_a_layout_never_passes_a_non_finite_value(bad, shape):
    layout = layouts.estimate_layout(*shape)
    a = np.zeros(shape)
    a[3, 0] = bad
    payload = layout.encode(1, 2, 3, a)
    assert layout.match(payload) is None
    with pytest.raises(WireError) as exc:
        wire.decode(payload, layouts=(layout,))
    assert exc.value.reason == "nonfinite"
    a[3, 0], a[0, 0] = 1.5e308, 1.5e308  # finite, though the sum overflows
    assert np.array_equal(layout.message(layout.match(layout.encode(1, 2, 3, a))).arrays["xhat"], a)


def test_a_layout_takes_any_float_array_of_its_shape_and_refuses_others():
    layout = layouts.estimate_layout(2, 4)
    a = np.arange(8.0).reshape(4, 2)
    for view in (a.T, np.asfortranarray(a.T), a.T.astype(np.float32), a.T.tolist()):
        m = wire.decode(layout.encode(1, 0, 0, view))
        assert np.array_equal(m.arrays["xhat"], np.asarray(view, dtype=float))
    for wrong in (np.zeros((4, 2)), np.zeros(8), np.zeros((2, 4, 1))):
        with pytest.raises(ValueError, match="shape"):
            layout.encode(1, 0, 0, wrong)
    with pytest.raises(TypeError):
        layout.encode(1, 0, 0)  # a value missing
    with pytest.raises(ValueError, match="counts"):
        layouts.state_layout(2, 2).encode(0, 1, 1, np.zeros(2), [3])  # a list of the wrong length


@pytest.mark.parametrize("case", range(8))
def test_a_layouts_values_of_a_decoded_message_are_what_it_matches(case):
    """Layout.values (the general path's reading, e.g. the plant's) gives what Layout.match gives."""
    layout, values, _ = _layouts()[case]
    payload = layout.encode(*values)
    assert layout.values(wire.decode(payload)) == list(layout.match(payload))


def test_a_layouts_values_take_a_minimal_encoding_and_refuse_what_is_not_of_its_types():
    layout = layouts.input_layout("input", 2, 2)
    u, xhat = np.array([0.5, -1.0]), np.arange(4.0).reshape(2, 2)
    minimal = wire.encode("input", 2, 9, 9, {"u": u, "xhat": xhat}, count=3, fired=True, missed=0,
                          delta_norm=0.25, threshold=1)  # small ints, an int threshold: other bytes
    assert layout.match(minimal) is None
    want = [2, 9, 9, u.tobytes(), xhat.tobytes(), 3, True, 0, 0.25, 1.0]
    assert layout.values(wire.decode(minimal)) == want
    missing = wire.decode(wire.encode("input", 2, 9, 9, {"u": u, "xhat": xhat}))  # no meta: each type's zero
    assert layout.values(missing) == [2, 9, 9, u.tobytes(), xhat.tobytes(), 0, False, 0, 0.0, 0.0]
    for bad in ({"count": "three"}, {"count": None}, {"delta_norm": [1.0]}):
        msg = wire.decode(wire.encode("input", 2, 9, 9, {"u": u, "xhat": xhat}, **bad))
        with pytest.raises((TypeError, ValueError)):
            layout.values(msg)
    with pytest.raises(ValueError, match="shape"):
        layout.values(wire.decode(wire.encode("input", 2, 9, 9, {"u": np.zeros(3), "xhat": xhat})))


def test_a_minimal_encoding_of_the_same_message_is_decoded_the_general_way():
    layout = layouts.estimate_layout(4, 2)
    payload = wire.encode("estimate", 2, 8, 0, {"xhat": np.ones((4, 2))})  # small ints: other bytes
    assert layout.match(payload) is None
    m = wire.decode(payload, layouts=(layout,))
    assert (m.kind, m.sender, m.step, m.seq) == ("estimate", 2, 8, 0) and np.array_equal(m.arrays["xhat"], np.ones((4, 2)))


@pytest.mark.parametrize("config", ["thesis", "fdi-bias"])
def test_a_realtime_final_report_at_its_longest_is_within_the_input_keys_bound(config):
    """The longest final report a realtime agent writes (every latency and age sample its run can hold) fits
    the bound the plant refuses beyond, and the plant's intake takes it."""
    from agent import robot as robot_mod
    from etswarm import scenario
    from etswarm.maths.analysis import design
    from etswarm.wire import sizes
    from sim_server.intake import Intake

    scn = scenario.load(config, overrides=["duration=0.2", "faults=[]"])
    sent = []

    class Port:
        def put_input(self, payload):
            sent.append(payload)

        def put_estimate(self, payload):
            pass

    args = robot_mod.parse_args([config, "--id", "2", "--run", "w", "--mode", "realtime"])
    r = robot_mod.Robot(robot_mod.Options.of(args), scn, design(scn), port=Port())
    deg = len(r.in_nb)
    for j in r.in_nb:
        r.latency_ms[j].extend([1e300] * sizes.max_latency_samples(scn.steps))
    r.age_ms.extend([1e300] * sizes.max_age_samples(deg, scn.steps))
    for reason in wire.REASONS:  # every reason, from every sender it hears, counted to the widest
        for sender in ["plant", *r.in_nb]:
            r.rejected[sender, reason] = 2**62
    r._bye(scn.steps)
    bound = sizes.of_run(scn, realtime=True)
    assert len(sent[-1]) <= bound.input
    intake = Intake(scn, np.zeros(scn.n_robots, dtype=np.int64), realtime=True)
    assert intake.read(2, sent[-1])[0] == "bye", intake.rejected
