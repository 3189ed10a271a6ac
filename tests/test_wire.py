"""The wire decoder rejects every kind of bad message (SPEC §9) and names why."""

import msgpack
import numpy as np
import pytest

from etswarm import wire
from etswarm.wire import EstimateInbox, WireError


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
    inbox = EstimateInbox([4], (4, 2))  # robot 1 on the ring hears robot 4 only
    assert inbox.accept(4, _estimate(sender=4, seq=0)).seq == 0
    cases = [
        (4, _estimate(sender=3, seq=1), "sender_mismatch"),  # robot 3's message on robot 4's key
        (3, _estimate(sender=3, seq=1), "foreign_sender"),  # robot 3 is not an in-neighbour
        (4, _estimate(sender=4, seq=0), "duplicate"),
        (4, _estimate(sender=4, seq=1, xhat=np.zeros((3, 2))), "shape"),
        (4, wire.encode("state", 4, 0, 5, {"x": np.zeros(2)}), "kind"),
    ]
    for key_sender, payload, reason in cases:
        with pytest.raises(WireError) as exc:
            inbox.accept(key_sender, payload)
        assert exc.value.reason == reason
    assert inbox.accept(4, _estimate(sender=4, seq=3)).seq == 3
    with pytest.raises(WireError) as exc:
        inbox.accept(4, _estimate(sender=4, seq=2))
    assert exc.value.reason == "stale"
    # the rejections did not disturb the sequence: the next one is still accepted
    assert inbox.accept(4, _estimate(sender=4, seq=4)).seq == 4


def test_direct_subscriber_callbacks_arrive_in_order_off_the_main_thread(caplog):
    """wire.subscribe on real loopback sessions: every sample, in order, on Zenoh's receiving thread (not the
    caller's), and a callback that raises is logged while the next samples still arrive."""
    import threading
    import time

    import e2e

    port = e2e.free_port(2)
    a = wire.open_session(str(e2e.SESSION), listen=[f"tcp/127.0.0.1:{port}"])
    b = wire.open_session(str(e2e.SESSION), listen=[f"tcp/127.0.0.1:{port + 1}"], connect=[f"tcp/127.0.0.1:{port}"])
    got, threads = [], set()

    def on(sample):
        n = int(sample.payload.to_bytes())
        threads.add(threading.get_ident())
        if n == 3:
            raise RuntimeError("boom")
        got.append(n)

    try:
        sub = wire.subscribe(b, "test/direct", on)  # noqa: F841
        pub = wire.reliable_publisher(a, "test/direct")
        deadline = time.monotonic() + 10
        while not wire.has_subscriber(pub) and time.monotonic() < deadline:
            time.sleep(0.01)
        for n in range(200):
            pub.put(str(n).encode())
        while len(got) < 199 and time.monotonic() < deadline:
            time.sleep(0.01)
    finally:
        a.close()
        b.close()
    assert got == [n for n in range(200) if n != 3]
    assert threading.get_ident() not in threads and len(threads) == 1  # one receiving thread (wire.RUNTIME)
    assert any("boom" in r.getMessage() or (r.exc_info and "boom" in str(r.exc_info[1])) for r in caplog.records)
