"""Only graph neighbours talk (docs/guide/launch.md, "Trust"): per-run identities, TLS with mutual authentication and access
control derived from the graph. The access control is checked rule by rule against the graph; the rest against
real secure launches (real processes, real TLS), which must still equal simulate."""

import itertools
import json
import os
import stat
import subprocess
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from etswarm.wire import acl, credentials, keys, layout, schema as wire
from etswarm.engine import batch
from etswarm import scenario

import e2e

RUN = "r1"


def _includes(rule: str, key: str) -> bool:
    """Zenoh key-expression inclusion, for the forms the rules use (chunks, ``*``, a trailing ``**``)."""
    r, k = rule.split("/"), key.split("/")
    for i, chunk in enumerate(r):
        if chunk == "**":
            return True
        if i >= len(k) or (chunk != "*" and chunk != k[i]):
            return False
    return len(r) == len(k)


def allowed(conf: dict, who: str, flow: str, message: str, key: str) -> bool:
    """Whether ``conf`` (an access_control section) lets ``message`` on ``key`` flow ``flow`` with ``who``."""
    assert conf["enabled"] and conf["default_permission"] == "deny"
    rules = {r["id"]: r for r in conf["rules"]}
    subjects = {s["id"] for s in conf["subjects"] if who in s["cert_common_names"]}
    for pol in conf["policies"]:
        if subjects & set(pol["subjects"]):
            for rid in pol["rules"]:
                r = rules[rid]
                assert r["permission"] == "allow"  # an explicit deny would beat any allow
                if flow in r["flows"] and message in r["messages"] and any(_includes(e, key) for e in r["key_exprs"]):
                    return True
    return False


def _keys(n):
    out = {keys.control(RUN), keys.all_alive(RUN), keys.alive(RUN, "plant")}
    for i in range(1, n + 1):
        out |= {keys.state(RUN, i), keys.estimate(RUN, i), keys.input_(RUN, i), keys.alive(RUN, i)}
    return out


@pytest.mark.parametrize("graph", [
    [],  # the thesis ring: i hears i-1
    ["graph.kind=edges", "graph.edges=[[1, 2], [1, 3], [1, 4], [2, 1], [3, 1], [4, 1]]"],  # fan-out from robot 1
])
def test_every_process_acl_against_the_graph_rule_by_rule(graph):
    scn = scenario.load(e2e.THESIS, overrides=graph)
    n, a = scn.n_robots, scn.adjacency
    roles = acl.roles(n)
    universe = _keys(n)
    puts_and_subs = ("put", "declare_subscriber")
    for role, who, flow, message, key in itertools.product(roles, roles, ("ingress", "egress"), puts_and_subs,
                                                           universe):
        conf = acl.for_process(scn, RUN, role)
        got = allowed(conf, who, flow, message, key)
        # what the graph says, written independently: (publisher, key) pairs that are data, and who may read them
        data = {(acl.PLANT, keys.state(RUN, i)): [acl.agent_role(i)] for i in range(1, n + 1)}
        data[(acl.PLANT, keys.control(RUN))] = [acl.agent_role(i) for i in range(1, n + 1)]
        for i in range(1, n + 1):
            data[(acl.agent_role(i), keys.input_(RUN, i))] = [acl.PLANT]
            data[(acl.agent_role(i), keys.estimate(RUN, i))] = [acl.agent_role(r + 1) for r in range(n) if a[r, i - 1]]
        if message == "put":  # data flows from its publisher to its readers only
            send = flow == "egress" and (role, key) in data and who in data[(role, key)]
            take = flow == "ingress" and (who, key) in data and role in data[(who, key)]
            want = send or take
        else:  # a reader declares its subscriber to the publisher; the publisher takes that declaration
            send = flow == "egress" and (who, key) in data and role in data[(who, key)]
            take = flow == "ingress" and (role, key) in data and who in data[(role, key)]
            want = send or take
        assert got == want, (role, who, flow, message, key)
    # liveliness: agents and the plant see each other's tokens, nobody else's
    for i in range(1, n + 1):
        conf = acl.for_process(scn, RUN, acl.agent_role(i))
        assert allowed(conf, acl.PLANT, "egress", "liveliness_token", keys.alive(RUN, i))
        assert allowed(conf, acl.PLANT, "ingress", "liveliness_token", keys.alive(RUN, "plant"))
        for j in range(1, n + 1):
            assert not allowed(conf, acl.agent_role(j), "egress", "liveliness_token", keys.alive(RUN, i))
        assert allowed(acl.for_process(scn, RUN, acl.PLANT), acl.agent_role(i), "ingress", "liveliness_token",
                       keys.alive(RUN, i))
    # the observer: nothing from any run process; from the mirror, it reads and never writes
    for role in roles:
        conf = acl.for_process(scn, RUN, role)
        assert not any(allowed(conf, acl.OBSERVER, f, m, k) for f, m, k in
                       itertools.product(("ingress", "egress"), puts_and_subs, universe))
    mirror = acl.for_mirror(RUN)
    assert allowed(mirror, acl.OBSERVER, "egress", "put", keys.mirror(RUN, keys.estimate(RUN, 2)))
    assert allowed(mirror, acl.OBSERVER, "ingress", "declare_subscriber", f"etswarm/{RUN}/mirror/**")
    assert not allowed(mirror, acl.OBSERVER, "ingress", "put", keys.mirror(RUN, keys.estimate(RUN, 2)))
    assert not allowed(mirror, acl.OBSERVER, "egress", "put", keys.estimate(RUN, 2))


def test_issued_identities_are_private_and_name_their_roles(tmp_path):
    from cryptography import x509
    from cryptography.x509.oid import NameOID

    out = credentials.issue(tmp_path / "cred", acl.roles(4))
    assert stat.S_IMODE(out.stat().st_mode) == 0o700
    assert sorted(p.name for p in out.iterdir()) == sorted(acl.roles(4))  # one folder per process, nothing else
    ca = x509.load_pem_x509_certificate((out / "plant" / "ca.pem").read_bytes())
    for role in acl.roles(4):
        own = out / role
        assert stat.S_IMODE(own.stat().st_mode) == 0o700
        assert sorted(p.name for p in own.iterdir()) == sorted(["ca.pem", f"{role}.pem", f"{role}.key"])  # no CA key
        assert (own / "ca.pem").read_bytes() == (out / "plant" / "ca.pem").read_bytes()
        assert stat.S_IMODE((own / f"{role}.key").stat().st_mode) == 0o600
        cert = x509.load_pem_x509_certificate((own / f"{role}.pem").read_bytes())
        assert cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value == role
        assert cert.issuer == ca.subject
        ca.public_key().verify(cert.signature, cert.tbs_certificate_bytes,
                               __import__("cryptography.hazmat.primitives.asymmetric.ec", fromlist=["ECDSA"])
                               .ECDSA(cert.signature_hash_algorithm))
    with pytest.raises(ValueError, match="agent-9"):
        credentials.tls(out / "agent-2", "agent-9")
    credentials.tls(out / "agent-2", "agent-2")  # its own folder: accepted
    with pytest.raises(ValueError, match="its own folder"):  # the run's whole set is nobody's to hold
        credentials.tls(out, "agent-2")
    (out / "agent-2" / "plant.key").write_bytes((out / "plant" / "plant.key").read_bytes())
    with pytest.raises(ValueError, match="other identities' keys"):  # nor a folder with another's key in it
        credentials.tls(out / "agent-2", "agent-2")


# ----------------------------------------------------------------------------- real secure launches


def _peer(connect, tls=None):
    """A Zenoh peer of the test's own that connects to ``connect`` (with ``tls``: the transport settings of an
    identity) and listens nowhere."""
    import zenoh

    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("listen/endpoints", "[]")
    conf.insert_json5("connect/endpoints", json.dumps([connect]))
    conf.insert_json5("transport/shared_memory/enabled", "false")  # (the run offers none; no /dev/shm segment)
    if tls:
        conf.insert_json5("transport/link/tls", json.dumps(tls))
    return zenoh.open(conf)


class Seen:
    def __init__(self, session, key):
        self.keys = []
        self.lock = threading.Lock()
        import zenoh

        self.sub = session.declare_subscriber(key, self._on, allowed_origin=zenoh.Locality.REMOTE)  # not its own

    def _on(self, sample):
        with self.lock:
            self.keys.append(str(sample.key_expr))

    def count(self, part=""):
        with self.lock:
            return sum(part in k for k in self.keys)


def _forgeries(session, run_id, k):
    """Well-formed messages no run process should take from this peer (each would change the run)."""
    z = np.full((4, 2), 50.0)
    session.put(keys.estimate(run_id, 1), layout.estimate_layout(4, 2).encode(1, k, 1, z))
    session.put(keys.state(run_id, 1), wire.encode("state", 0, k, k, {"x": np.full(2, 50.0)}, counts=[0]))
    session.put(keys.input_(run_id, 3), layout.input_layout("input", 4, 2).encode(3, k, 0, np.full(2, 9.0), z, 0,
                                                                                   False, 0, 0.0, 0.0))
    session.put(keys.control(run_id), wire.encode("stop", 0, 0, 0, reason="forged"))


def _equal_to_simulate(out, duration, rejected=None):
    summary, ts = e2e.load_run(out)
    assert summary["complete"] is True, summary.get("error")
    res = batch.simulate(scenario.load(e2e.THESIS, overrides=[f"duration={duration}"]))
    np.testing.assert_array_equal(ts["fired"], res.fired)
    np.testing.assert_allclose(ts["x"], res.x, atol=1e-9, rtol=0)
    assert summary["rejected"] == (rejected or {})  # nothing forged got as far as the application
    return summary


@pytest.fixture
def run_id(request):
    rid = f"s{os.getpid()}-{abs(hash(request.node.name)) % 10**8}"
    yield rid
    e2e.kill_tagged(rid)


def test_outsiders_cannot_connect_read_or_write(tmp_path, run_id):
    """Without credentials (plain TCP to a TLS endpoint) and with a certificate of another authority."""
    launch = e2e.SecureLaunch(tmp_path, run_id, 3.0)
    peers = []
    try:
        other = credentials.issue(tmp_path / "other", ["agent-2"])  # a real certificate, wrong authority
        plain = _peer("tcp/" + launch.plant_endpoint.split("/", 1)[1])
        foreign = _peer(launch.plant_endpoint, credentials.tls(other / "agent-2", "agent-2"))
        peers = [plain, foreign]
        seen = [Seen(p, "etswarm/**") for p in peers]
        time.sleep(1.5)
        for p in peers:
            _forgeries(p, run_id, 100)
        assert launch.wait() == 0, "".join(launch.err)
        assert [s.count() for s in seen] == [0, 0]
        _equal_to_simulate(launch.out, 3.0)
    finally:
        for p in peers:
            p.close()
        launch.kill()
    assert not launch.cred.exists()  # the run's keys are gone with it
    e2e.assert_no_process_left(run_id)


def _credential_folders(run_id) -> dict:
    """The ``--credentials`` folder each process of run ``run_id`` was started with, by its role."""
    out = {}
    for p in e2e.project_processes(run_id):
        try:
            cmd = p.cmdline()
        except Exception:
            continue
        if "--credentials" in cmd and ("sim_server" in cmd or "agent" in cmd):
            role = "plant" if "sim_server" in cmd else f"agent-{cmd[cmd.index('--id') + 1]}"
            out[role] = Path(cmd[cmd.index("--credentials") + 1])
    return out


def _every_folder(run_id) -> dict:
    held = {}
    deadline = time.monotonic() + 30
    while len(held) < 5 and time.monotonic() < deadline:  # every process, each with its own folder
        held = _credential_folders(run_id)
        time.sleep(0.1)
    assert sorted(held) == ["agent-1", "agent-2", "agent-3", "agent-4", "plant"]
    return held


def test_an_insider_with_agent_2s_identity_is_held_to_agent_2s_rights(tmp_path, run_id):
    # (5 s: its two sessions of robot 2 must outlast the plant's grace of 2 s before the run ends)
    launch = e2e.SecureLaunch(tmp_path, run_id, 5.0)
    insider = quiet = None
    try:
        held = _every_folder(run_id)
        for role, folder in held.items():
            assert sorted(p.name for p in folder.rglob("*.key")) == [f"{role}.key"], role  # its key alone
        own = held["agent-2"]  # the insider holds what agent 2's process holds, nothing more
        insider = _peer(launch.plant_endpoint, credentials.tls(own, "agent-2"))
        # it says it is robot 2 (a second session of that identity); another of its sessions says nothing
        token = insider.liveliness().declare_token(keys.session(run_id, 2, str(insider.info.zid())))
        quiet = _peer(launch.plant_endpoint, credentials.tls(own, "agent-2"))
        deadline = time.monotonic() + 20
        while not (list(quiet.info.peers_zid()) and list(insider.info.peers_zid())):
            # (linked before the plant's grace starts counting: a loaded machine can take seconds to link)
            assert time.monotonic() < deadline and launch.proc.poll() is None, "".join(launch.err)
            time.sleep(0.02)
        hears_1 = Seen(insider, keys.estimate(run_id, 1))  # 1 -> 2 is a link: agent 2 may read robot 1
        hears_4 = Seen(insider, keys.estimate(run_id, 4))  # 4 -> 1 only: not agent 2's to read
        states = Seen(insider, keys.state(run_id, 1))  # robot 1's true position: the plant's to robot 1 only
        inputs = [Seen(insider, keys.input_(run_id, i)) for i in (1, 3, 4)]  # the others' inputs: the plant's
        time.sleep(1.5)
        for k in (200, 400, 600):
            _forgeries(insider, run_id, k)  # (a stop on the control key among them)
            time.sleep(0.2)
        assert launch.wait() == 0, "".join(launch.err)
        assert hears_1.count() > 0  # connected, and let through where the graph says
        assert hears_4.count() == 0 and states.count() == 0
        assert [s.count() for s in inputs] == [0, 0, 0]
        summary = _equal_to_simulate(launch.out, 5.0)  # (complete: the forged stop ended nothing)
        ids = summary["identities"]
        assert [d["robot"] for d in ids["duplicates"]] == ["2"]
        assert str(insider.info.zid()) in ids["duplicates"][0]["sessions"]
        assert [u["session"] for u in ids["unknown_sessions"]] == [str(quiet.info.zid())]
        assert "identity is held by 2 sessions" in "".join(launch.err)
        del token
    finally:
        for p in (insider, quiet):
            if p is not None:
                p.close()
        launch.kill()
    e2e.assert_no_process_left(run_id)


def test_the_observer_credential_reads_the_mirror_and_cannot_write(tmp_path, run_id):
    import zenoh

    launch = e2e.SecureLaunch(tmp_path, run_id, 3.0)
    obs = None
    try:
        obs = zenoh.open(zenoh.Config.from_file(str(launch.observer_file)))
        mirror = Seen(obs, f"etswarm/{run_id}/mirror/**")
        deadline = time.monotonic() + 20
        while not list(obs.info.peers_zid()) and time.monotonic() < deadline:
            time.sleep(0.02)  # the session file's quick retries find the plant once it listens
        time.sleep(1.5)
        _forgeries(obs, run_id, 300)  # on the run's keys: no link carries them anywhere
        obs.put(keys.mirror(run_id, keys.estimate(run_id, 1)), b"\x00")  # and on the mirror: nobody takes it
        assert launch.wait() == 0, "".join(launch.err)
        assert mirror.count("/plant/1/state") > 100 and mirror.count("/estimate") > 10
        _equal_to_simulate(launch.out, 3.0)
    finally:
        if obs is not None:
            obs.close()
        launch.kill()
    e2e.assert_no_process_left(run_id)


def test_an_insiders_flood_of_huge_messages_on_its_own_keys_changes_nothing(tmp_path, run_id):
    """100 MB payloads on agent 2's own estimate and input keys, from a peer holding agent 2's identity: Zenoh
    drops them while it reassembles them (every process takes at most its run's largest message); 20 kB ones,
    which arrive whole (one batch, no reassembly), are refused before decoding, counted as robot 2's and make it
    a suspect. The run completes equal to simulate. (60 kB ones came whole only through Zenoh's shared memory,
    which is off now: they are split, and dropped like the huge ones.)"""
    import zenoh

    launch = e2e.SecureLaunch(tmp_path, run_id, 5.0)
    insider = None
    n_big = 12
    try:
        own = _every_folder(run_id)["agent-2"]
        insider = _peer(launch.plant_endpoint, credentials.tls(own, "agent-2"))
        started = Seen(insider, keys.estimate(run_id, 1))
        deadline = time.monotonic() + 60
        while started.count() < 3:  # the run is on
            assert time.monotonic() < deadline and launch.proc.poll() is None, "".join(launch.err)
            time.sleep(0.05)
        pubs = [insider.declare_publisher(k, congestion_control=zenoh.CongestionControl.BLOCK,
                                          reliability=zenoh.Reliability.RELIABLE)
                for k in (keys.estimate(run_id, 2), keys.input_(run_id, 2))]
        huge, big = bytes(100_000_000), bytes(20_000)
        for _ in range(2):
            for p in pubs:
                p.put(huge)
        for _ in range(n_big):
            for p in pubs:
                p.put(big)
        assert launch.wait() == 0, "".join(launch.err)
        # robot 3 (robot 2's only out-neighbour) and the plant each refused every 20 kB one, nothing else
        summary = _equal_to_simulate(launch.out, 5.0, rejected={"2": {"oversize": 2 * n_big}})
        assert summary["rejected_by_receiver"] == {"plant": {"2": {"oversize": n_big}},
                                                   "3": {"2": {"oversize": n_big}}}
        assert [s["sender"] for s in summary["suspects"]] == ["2"]
        assert summary["suspects"][0]["reported_by"] == ["plant", "3"]
        err = "".join(launch.err)
        assert "rejected a message from robot 2 on etswarm/" in err and "/agent/2/input: oversize" in err
        assert "robot 3 rejected a message from robot 2 on etswarm/" in err and "robot 2 is suspect" in err
    finally:
        if insider is not None:
            insider.close()
        launch.kill()
    e2e.assert_no_process_left(run_id)


@pytest.mark.parametrize("when", ["starting", "running"])
def test_a_launcher_killed_with_sigkill_leaves_no_process_and_no_key(tmp_path, run_id, when):
    import zenoh

    launch = e2e.SecureLaunch(tmp_path, run_id, 60.0)
    obs = None
    try:
        held = _every_folder(run_id)  # (the processes are born: still importing)
        assert all(f.exists() for f in held.values())
        if when == "running":
            obs = zenoh.open(zenoh.Config.from_file(str(launch.observer_file)))
            ticks = Seen(obs, f"etswarm/{run_id}/mirror/plant/1/state")
            deadline = time.monotonic() + 60
            while ticks.count() < 200:
                assert time.monotonic() < deadline, "".join(launch.err)
                time.sleep(0.05)
        os.kill(launch.proc.pid, 9)  # the launcher alone: it can tell nobody
        launch.proc.wait()
        e2e.assert_no_process_left(run_id, within=5.0)
        deadline = time.monotonic() + 5.0
        while launch.cred.exists() and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not launch.cred.exists()  # every key gone, removed by the processes themselves
        if when == "running":
            summary, ts = e2e.load_run(launch.out)  # and what the plant had, written
            assert summary["complete"] is False and "started the plant is gone" in summary["error"]
            assert summary["steps_done"] >= 200 and ts["x"].shape[0] == summary["steps_done"]  # (samples)
    finally:
        if obs is not None:
            obs.close()
        launch.kill()


def test_a_launch_on_an_empty_kernel_cache_completes(tmp_path, run_id):
    """A fresh install: every process compiles its kernels while the others wait (a compiling agent is on its
    way, not dead)."""
    cache = tmp_path / "numba-cache"
    env = dict(os.environ, NUMBA_CACHE_DIR=str(cache))
    proc = subprocess.run(e2e.launch_cmd(tmp_path / "run", run_id, e2e.free_port(), "--set", "duration=1",
                                         "--no-rerun"), capture_output=True, text=True, timeout=400, env=env,
                          start_new_session=True)
    assert proc.returncode == 0, proc.stderr
    assert len(list(cache.rglob("*.nbi"))) > 5  # it did compile, into the empty cache
    summary, _ = e2e.load_run(tmp_path / "run")
    assert summary["complete"] is True
    e2e.assert_no_process_left(run_id)
