"""The Zenoh transport of a distributed run: sessions, publishers and subscriptions (docs/guide/launch.md).

The only module of the library that imports zenoh. Transport settings stay
in the JSON5 session file plus ``--listen``/``--connect`` overrides.
"""

from __future__ import annotations

import logging
from threading import get_ident


def session_config(config_path: str | None, *, listen=(), connect=(), tls: dict | None = None,
                   access_control: dict | None = None, lease_s: float | None = None, keep_alive: int | None = None,
                   max_message_bytes: int | None = None, gossip_links: bool = True):
    """A ``zenoh.Config`` from the project's JSON5 session file plus ``--listen/--connect`` overrides, and for
    a secure run its TLS links (:func:`etswarm.wire.credentials.tls`) and access control (:mod:`etswarm.wire.acl`);
    ``lease_s``/``keep_alive``: how long a silent link lives and how many keep-alives a lease holds
    (``[deployment]``: a real outage shorter than the lease leaves the links, and the run, standing); a
    reliable put that finds the link's queue full waits as long (:data:`BLOCK_WAIT_KEY`); Zenoh's shared
    memory is off, whatever the session file says (its buffers can vanish under load, and messages with them);
    ``max_message_bytes``: the largest message the process takes (:mod:`etswarm.wire.sizes`), Zenoh's
    defragmentation limit (a longer message is dropped while it is reassembled, before it costs its memory);
    ``gossip_links`` False: no link to a peer gossip tells of, only to ``connect`` (retried quickly: a neighbour
    that starts later is linked within :data:`PEER_RETRY` ms, and one that restarts is linked again)."""
    import json

    import zenoh

    conf = zenoh.Config.from_file(str(config_path)) if config_path else zenoh.Config()
    # no shared memory: Zenoh puts a message of 3 kB or more (an estimate of 128 robots in 3-D) into a shared
    # segment whose buffers live only while a watchdog thread of each process confirms them every 50 ms; on a
    # loaded machine that thread overruns and the buffers go, and with them messages of a reliable key (a
    # launch of 256 robots on 2 cores: "timer overrun", then a broadcast that never came)
    conf.insert_json5("transport/shared_memory/enabled", "false")
    if lease_s is not None:
        conf.insert_json5("transport/link/tx/lease", json.dumps(int(round(lease_s * 1000))))
        # a reliable put that finds no room waits as long as a silent link lives, not Zenoh's 5 s: past that
        # wait Zenoh closes the link, and what was queued on it is lost (a receiver busy for 5-10 s, as 256
        # robots on 2 cores can be, or a real outage under the lease, must not lose messages)
        conf.insert_json5(BLOCK_WAIT_KEY, json.dumps(int(round(lease_s * 1e6))))
    if keep_alive is not None:
        conf.insert_json5("transport/link/tx/keep_alive", json.dumps(int(keep_alive)))
    if max_message_bytes is not None:
        conf.insert_json5("transport/link/rx/max_message_size", json.dumps(int(max_message_bytes)))
    if listen:
        conf.insert_json5("listen/endpoints", json.dumps(list(listen)))
    if connect:
        conf.insert_json5("connect/endpoints", json.dumps(list(connect)))
    if not gossip_links:  # no gossip at all: at N = 256 its traffic, and two peers that heard of each other
        conf.insert_json5("scouting/gossip/enabled", "false")  # opening links at once, kept links from coming up
        conf.insert_json5("scouting/gossip/autoconnect", "{router: [], peer: []}")
        conf.insert_json5("connect/retry", PEER_RETRY)
    if tls is not None:
        for ep in [*listen, *connect]:
            if not str(ep).startswith("tls/"):
                raise ValueError(f"endpoint {ep}: a secure run links over tls/ only")
        conf.insert_json5("transport/link/tls", json.dumps(tls))
    if access_control is not None:
        conf.insert_json5("access_control", json.dumps(access_control))
    return conf


BLOCK_WAIT_KEY = "transport/link/tx/queue/congestion_control/block/wait_before_close"  # [µs]
PEER_RETRY = "{period_init_ms: 50, period_max_ms: 1000, period_increase_factor: 2}"  # [ms] (see session_config)


def open_session(config_path: str | None, *, listen=(), connect=(), tls: dict | None = None,
                 access_control: dict | None = None, lease_s: float | None = None, keep_alive: int | None = None,
                 max_message_bytes: int | None = None, gossip_links: bool = True):
    """Open a Zenoh session (peer, loopback, multicast scouting off by the session file).

    Zenoh's receiving runtime gets one worker thread (``ZENOH_RUNTIME``, unless the environment sets it):
    every subscriber callback of the process then runs on that one thread, so callbacks never contend for
    the interpreter lock.
    """
    import os

    os.environ.setdefault("ZENOH_RUNTIME", RUNTIME)
    import zenoh

    if os.environ.get("RUST_LOG"):  # Zenoh's own log, on stderr, only when asked for (docs/guide/launch.md)
        zenoh.try_init_log_from_env()
    return zenoh.open(session_config(config_path, listen=listen, connect=connect, tls=tls,
                                     access_control=access_control, lease_s=lease_s, keep_alive=keep_alive,
                                     max_message_bytes=max_message_bytes, gossip_links=gossip_links))


RUNTIME = "(rx: (worker_threads: 1))"  # Zenoh's runtime settings (RON), see open_session
#: How long a put to observers waits for room before it drops [µs]: an observer that stops reading costs the
#: run at most this per message.
OBSERVER_DROP_WAIT_US = 10
#: The observer session's defragmentation limit [bytes]: observers send nothing the plant takes.
OBSERVER_MAX_MESSAGE = 4096


def open_observer_session(config_path: str | None, *, listen, tls: dict | None = None,
                          access_control: dict | None = None):
    """A session for observers only (the run's mirror, :mod:`sim_server.mirror`): it listens on ``listen``,
    connects to nothing and tells nobody of other peers (gossip off), and gives up on a full queue almost at
    once, so nothing an observer does reaches the run's own sessions."""
    import os

    os.environ.setdefault("ZENOH_RUNTIME", RUNTIME)
    import zenoh

    conf = session_config(config_path, listen=listen, tls=tls, access_control=access_control,
                          max_message_bytes=OBSERVER_MAX_MESSAGE)  # (observers send nothing the plant takes)
    conf.insert_json5("connect/endpoints", "[]")
    conf.insert_json5("scouting/gossip/enabled", "false")
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("transport/link/tx/queue/congestion_control/drop/wait_before_drop", str(OBSERVER_DROP_WAIT_US))
    return zenoh.open(conf)


def dropping_publisher(session, key: str):
    """A publisher that drops rather than waits when a receiver's queue is full (the observers' mirror)."""
    import zenoh

    return session.declare_publisher(key, congestion_control=zenoh.CongestionControl.DROP,
                                     reliability=zenoh.Reliability.BEST_EFFORT)


def port_taken(exc: Exception) -> bool:
    """Whether a session failed to open because its listen port is taken."""
    text = str(exc).lower()
    return "address already in use" in text or "already in use" in text or "addrinuse" in text


def reliable_publisher(session, key: str):
    """A publisher that never drops under load (congestion control BLOCK, reliable).

    Loss is the network model's job, never the transport's.
    """
    import zenoh

    return session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK,
                                     reliability=zenoh.Reliability.RELIABLE)


def put(session, publisher, payload: bytes) -> bool:
    """Publish ``payload``; False, and nothing sent, when the session is already closed (a callback still
    running while its process shuts down must not end in a traceback). Any other failure is raised."""
    try:
        publisher.put(payload)
        return True
    except Exception:
        if session.is_closed():
            return False
        raise


def has_subscriber(publisher) -> bool:
    """Whether a publisher currently reaches at least one subscriber."""
    return bool(publisher.matching_status.matching)


def subscribe(session, key: str, callback):
    """Subscribe ``callback`` to ``key``; it runs on Zenoh's receiving thread itself.

    zenoh-python's default ("indirect") callbacks hand each sample to one extra
    Python thread per subscriber: a thread switch per message. A direct
    callback skips it, but the Rust thread then gets a fresh Python thread
    state for every call (an mmap/munmap of its frame stack each time), unless
    the thread's state is kept: the first call on each receiving thread takes
    a lasting reference to it (``PyGILState_Ensure`` without its release).
    """
    import zenoh

    def direct(sample):
        if get_ident() not in _PINNED:
            _keep_thread_state()
        try:
            callback(sample)
        except Exception:  # zenoh-python drops what a direct callback raises: say it
            _logger.exception("the callback of %s failed", key)

    return session.declare_subscriber(key, zenoh.handlers.Callback(direct, indirect=False))


_logger = logging.getLogger(__name__)
_PINNED: set = set()  # idents of the receiving threads whose Python thread state is kept


def _keep_thread_state():
    import ctypes

    ctypes.pythonapi.PyGILState_Ensure()  # the GIL is held here: this only raises the thread's count
    _PINNED.add(get_ident())
