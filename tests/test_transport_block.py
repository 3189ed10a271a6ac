"""Zenoh settings that keep a reliable key's messages from being lost: a reliable put to a receiver that stops
reading for longer than Zenoh's 5 s waits for the lease, and loses nothing; no shared memory.

Real loopback sessions (the project's session file: multicast scouting off), each case in a process of its own
(Zenoh's receiving runtime is one per process). The receiver's callback holds its receiving thread for
``STALL_S``, between Zenoh's own wait before closing a link (5 s) and the run's lease (10 s), while the sender
puts more than the sockets can buffer.
"""

import json
import subprocess
import sys
import textwrap

import e2e

STALL_S = 6.5
SENT = 400  # 60 kB each: more than loopback's socket buffers hold

_CASE = """
    import json, sys, threading, time
    from etswarm.wire import transport

    session, port, lease, stall, sent = sys.argv[1], int(sys.argv[2]), sys.argv[3], float(sys.argv[4]), int(sys.argv[5])
    lease = None if lease == "none" else float(lease)
    a = transport.open_session(session, listen=[f"tcp/127.0.0.1:{port}"], lease_s=lease)
    b = transport.open_session(session, listen=[f"tcp/127.0.0.1:{port + 1}"], connect=[f"tcp/127.0.0.1:{port}"],
                               lease_s=lease)
    got = []

    def on(sample):
        got.append(len(sample.payload.to_bytes()))
        if len(got) == 1:
            time.sleep(stall)  # the receiver stops reading: its receiving thread is busy

    sub = transport.subscribe(b, "test/block", on)
    pub = transport.reliable_publisher(a, "test/block")
    deadline = time.monotonic() + 10
    while not transport.has_subscriber(pub) and time.monotonic() < deadline:
        time.sleep(0.01)
    for _ in range(sent):
        transport.put(a, pub, bytes(60000))
    deadline, last, quiet = time.monotonic() + stall + 10, -1, time.monotonic()
    while len(got) < sent and time.monotonic() < deadline:  # (until all came, or none for 2 s)
        time.sleep(0.05)
        if len(got) != last:
            last, quiet = len(got), time.monotonic()
        elif time.monotonic() - quiet > 2:
            break
    print(json.dumps({"got": len(got)}))
    a.close()
    b.close()
"""


def _start(lease: str, port: int):
    return subprocess.Popen([sys.executable, "-c", textwrap.dedent(_CASE), str(e2e.SESSION), str(port), lease,
                             str(STALL_S), str(SENT)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def test_a_put_blocked_longer_than_zenohs_5_s_waits_for_the_lease_and_loses_nothing():
    port = e2e.free_port(4)
    ours, zenohs = _start("10", port), _start("none", port + 2)  # (the two at once: they mostly wait)
    out_ours, err_ours = ours.communicate(timeout=120)
    out_zenoh, err_zenoh = zenohs.communicate(timeout=120)
    assert ours.returncode == 0, err_ours
    assert zenohs.returncode == 0, err_zenoh
    # with the lease's wait every message arrives; with Zenoh's 5 s the link was closed and its queue lost,
    # which is what a run of 256 robots on 2 cores met (a broadcast that never came: a "gap")
    assert json.loads(out_ours)["got"] == SENT
    assert json.loads(out_zenoh)["got"] < SENT


def test_shared_memory_is_off_whatever_the_session_file_says(tmp_path):
    """Zenoh puts messages of 3 kB or more into shared buffers that vanish when a process's watchdog thread
    overruns on a loaded machine (a 256-robot launch on 2 cores lost broadcasts so): every session is without."""
    from etswarm.wire import transport

    asks = tmp_path / "shm.json5"
    asks.write_text('{ mode: "peer", scouting: { multicast: { enabled: false } }, '
                    'transport: { shared_memory: { enabled: true } } }')
    import zenoh

    key = "transport/shared_memory/enabled"
    assert json.loads(zenoh.Config().get_json(key)) is True  # Zenoh's default: the setting is needed
    for path in (str(e2e.SESSION), str(asks), None):
        assert json.loads(transport.session_config(path, lease_s=10).get_json(key)) is False


def test_an_observers_session_file_asks_for_no_shared_memory(tmp_path):
    """The file a user opens with ``zenoh.Config.from_file`` to watch a run: Zenoh's default would make a segment
    in /dev/shm for the observer's process, though the run's sessions never offer shared memory."""
    import zenoh

    from etswarm.wire import credentials

    cred = credentials.issue(tmp_path / "cred", ["observer"])
    path = credentials.observer_session(credentials.role_dir(cred, "observer"), "tls/127.0.0.1:7999",
                                        tmp_path / "observer.json5")
    conf = zenoh.Config.from_file(str(path))
    assert json.loads(conf.get_json("transport/shared_memory/enabled")) is False
    assert json.loads(conf.get_json("connect/endpoints")) == ["tls/127.0.0.1:7999"]  # (and still the observer's)
