"""Several agents per process (docs/guide/big-teams.md): the robot lists of a process, the groups of a plan and
each group's command line, checked against the graph written out here, without processes; and what an agent
that never got ready or failed at its start says (one agent process, alone)."""

import argparse
import logging
import random

import numpy as np
import pytest

from etswarm import scenario
from etswarm.app import procargs
from etswarm.app.launch import plan as plans

import e2e


@pytest.mark.parametrize("text,robots", [("5", [5]), ("5-8", [5, 6, 7, 8]), ("1,3-4,9", [1, 3, 4, 9]),
                                         (" 2 , 7 ", [2, 7])])
def test_a_process_is_given_its_robots_as_numbers_and_ranges(text, robots):
    assert procargs.robot_ids(text) == robots


@pytest.mark.parametrize("text", ["0", "3-1", "1,1", "1-3,2", "x", "", "1-", "-2", f"1-{procargs.GROUP_MAX + 1}"])
def test_a_wrong_robot_list_is_refused(text):
    with pytest.raises(argparse.ArgumentTypeError):
        procargs.robot_ids(text)


def test_a_robot_list_is_written_so_that_it_reads_back():
    rng = random.Random(3)
    for _ in range(200):
        robots = sorted(rng.sample(range(1, 60), rng.randint(1, 20)))
        text = procargs.robot_list(robots)
        assert procargs.robot_ids(text) == robots
        assert text.count(",") == sum(1 for a, b in zip(robots, robots[1:]) if b != a + 1)  # runs, not items


def _plan(config=e2e.THESIS, **kw):
    return plans.make_plan(config, out="run", port=20000, **kw)


def test_a_plan_groups_consecutive_robots_k_at_a_time():
    p = _plan(overrides=["robots.initial_positions={random = 'uniform', count = 10, low = -1.0, high = 1.0}",
                         "graph.kind='ring'", "tasks.formation_shape={shape = 'circle', scale = 1.0}"],
              agents_per_process=4)
    assert p.groups == [[1, 2, 3, 4], [5, 6, 7, 8], [9, 10]]
    assert _plan().groups == [[1], [2], [3], [4]]  # (the default: one robot a process)


def test_a_group_never_spans_two_hosts():
    class Hosts:  # robots 1..3 on one host, 4..10 on another
        def address(self, who):
            return "10.0.0.9" if who == "plant" else "10.0.0.1" if who in (1, 2, 3) else "10.0.0.2"

        def prefix(self, who):
            return []

    p = _plan(overrides=["robots.initial_positions={random = 'uniform', count = 10, low = -1.0, high = 1.0}",
                         "graph.kind='ring'", "tasks.formation_shape={shape = 'circle', scale = 1.0}"],
              agents_per_process=4)
    p.deployment = Hosts()
    assert p.groups == [[1, 2, 3], [4, 5, 6, 7], [8, 9, 10]]

    class RoundRobin(Hosts):  # how --hosts 2 spreads them: odd robots on one host, even on the other
        def address(self, who):
            return "10.0.0.9" if who == "plant" else f"10.0.0.{who % 2 + 1}"

    p.deployment = RoundRobin()
    assert p.groups == [[1, 3, 5, 7], [2, 4, 6, 8], [9], [10]]
    assert _values(p.group_cmd([1, 3, 5, 7]), "--id") == ["1,3,5,7"]


def _values(cmd, flag):
    return [cmd[k + 1] for k, a in enumerate(cmd) if a == flag]


def test_each_robot_of_a_group_keeps_its_own_port_and_identity():
    p = _plan(credentials="/creds", agents_per_process=2)
    cmd = p.group_cmd([3, 4])
    assert _values(cmd, "--id") == ["3-4"]
    assert _values(cmd, "--listen") == ["tls/127.0.0.1:20003", "tls/127.0.0.1:20004"]
    assert _values(cmd, "--credentials") == ["/creds/agent-3", "/creds/agent-4"]  # never the run's whole set
    assert _values(cmd, "--connect") == ["tls/127.0.0.1:20000"]
    insecure = _plan(agents_per_process=2).group_cmd([1, 2])
    assert insecure.count("--insecure") == 1 and "--credentials" not in insecure
    assert _values(insecure, "--listen") == ["tcp/127.0.0.1:20001", "tcp/127.0.0.1:20002"]
    # the shell script starts the same processes: one command per group
    text = plans.shell_plan(p)
    assert "AGENT_PROCS=2" in text and "AGENT_CMD_2=" in text and "AGENT_CMD_3=" not in text


def test_graph_links_join_each_pair_of_neighbours_once_and_a_fresh_agent_to_all_of_its_own():
    p = _plan("swarm-64", agents_per_process=4)
    scn = scenario.load("swarm-64")
    a = scn.adjacency != 0
    neighbour_pairs = {(min(i, j) + 1, max(i, j) + 1) for i, j in zip(*np.nonzero(a | a.T))}
    linked = []
    for g in p.groups:
        cmd = p.group_cmd(g)
        for v in _values(cmd, "--link"):
            r, ep = v.split("=")
            assert int(r) in g
            linked.append(tuple(sorted((int(r), int(ep.rsplit(":", 1)[1]) - 20000))))
    assert len(linked) == len(set(linked)) and set(linked) == neighbour_pairs  # each pair once, no other
    assert len(neighbour_pairs) < 64 * 63 // 2 // 10  # (the mesh it replaces is ten times larger)
    fresh = p.agent_cmd(40, fresh=True)
    mine = {int(v.rsplit(":", 1)[1]) - 20000 for v in _values(fresh, "--link")}
    assert mine == {j + 1 for j in np.flatnonzero(a[39] | a[:, 39])}
    # a mesh run (the default) links by gossip: no --link at all
    assert "--link" not in _plan(agents_per_process=2).group_cmd([1, 2])


def test_an_agent_that_never_got_ready_says_what_it_waited_for():
    """What a robot of a big team tells when the run ends before it is ready: the in-neighbours it never heard,
    and whether it saw the plant and reached its subscriber (each checked against what it was given)."""
    from agent import robot as robot_mod
    from etswarm.maths.analysis import design

    class Port:
        matched = False

        def put_estimate(self, payload):
            pass

        def reaches_plant(self):
            return self.matched

    scn = scenario.load("swarm-64", overrides=["duration=0.01"])
    args = robot_mod.parse_args(["swarm-64", "--id", "10", "--run", "r"])
    port = Port()
    r = robot_mod.Robot(robot_mod.Options.of(args), scn, design(scn), port=port)
    want = sorted(int(j) + 1 for j in np.flatnonzero(scn.adjacency[9]))
    assert r.in_nb == want and len(want) >= 2
    assert r.unready() == f"no hello from in-neighbours {want}; the plant's liveliness token never seen"
    r.heard = set(want[:-1])
    r.plant_alive = True
    assert r.unready() == f"no hello from in-neighbours {want[-1:]}; its input never matched the plant's subscriber"
    r.heard, port.matched = set(want), True
    assert r.unready().startswith("nothing")


@pytest.mark.parametrize("reason, level", [("the plant stopped the run: interrupted", logging.INFO),
                                           ("start-up timed out (no plant)", logging.WARNING)])
def test_an_unready_robot_warns_only_when_the_plant_did_not_tell_it_to_stop(caplog, reason, level):
    """A Ctrl-C of a launch stops agents still starting: the plant said why, so their not-ready line is detail
    (INFO); a robot that gave up on its own warns."""
    from agent import robot as robot_mod
    from etswarm.maths.analysis import design

    class Port:
        def put_estimate(self, payload):
            pass

        def reaches_plant(self):
            return False

    scn = scenario.load("thesis", overrides=["duration=0.01"])
    r = robot_mod.Robot(robot_mod.Options.of(robot_mod.parse_args(["thesis", "--id", "2", "--run", "r"])), scn,
                        design(scn), port=Port())
    r.exit_code, r.exit_reason = 3, reason
    with caplog.at_level(logging.DEBUG, logger=robot_mod.logger.name):
        r.leave()
    unready = [rec for rec in caplog.records if "was not ready" in rec.getMessage()]
    assert len(unready) == 1 and unready[0].levelno == level


def test_an_agent_that_fails_by_its_own_error_before_its_sessions_says_so_with_its_own_status():
    """A bug in an agent's start (here its sessions' set-up raising) is not bad input: its traceback is kept,
    and its status (EXIT_START_FAILED) is the one the launcher ends the run on at once; an unreadable file is
    one line and status 2."""
    import subprocess
    import sys

    code = ("import sys, agent.robot as r\n"
            "def boom(*a): raise {exc}\n"
            "r._sessions = boom\n"
            "sys.exit(r.main(['thesis', '--id', '2', '--run', 'r1', '--insecure']))\n")
    for exc, status in (("RuntimeError('a bug')", procargs.EXIT_START_FAILED),
                        ("FileNotFoundError(2, 'No such file or directory', '/nowhere/cert.pem')", 2)):
        p = subprocess.run([sys.executable, "-c", code.format(exc=exc)], capture_output=True, text=True,
                           cwd=e2e.ROOT, timeout=120)
        assert p.returncode == status, p.stderr
        if status == 2:
            assert p.stderr.strip() == "agent 2: error: No such file or directory: /nowhere/cert.pem", p.stderr
        else:
            assert "could not start" in p.stderr and "RuntimeError: a bug" in p.stderr, p.stderr


def test_a_robot_waiting_for_its_links_says_hello_ever_less_often_down_to_the_ready_pace(monkeypatch):
    """While not ready a robot's hellos thin out from every start-up round (a link that comes up at once is
    confirmed at once) to READY_HELLO_EVERY_S: 256 robots waiting for their links put 12 800 hellos a second
    at one a round, each handled in Python by every out-neighbour, while their TLS handshakes need the cores."""
    from agent import robot as robot_mod
    from etswarm.maths.analysis import design

    class Port:
        def __init__(self):
            self.sent = []

        def put_estimate(self, payload):
            self.sent.append(clock[0])

        def reaches_plant(self):
            return False  # never ready: the plant's subscriber is not matched

    clock = [100.0]
    monkeypatch.setattr(robot_mod.time, "monotonic", lambda: clock[0])
    scn = scenario.load("thesis", overrides=["duration=0.01"])
    port = Port()
    r = robot_mod.Robot(robot_mod.Options.of(robot_mod.parse_args(["thesis", "--id", "2", "--run", "r"])), scn,
                        design(scn), port=port)
    r.begin_startup()
    r.plant_alive = True
    rounds = int(5.0 / robot_mod.HELLO_EVERY_S)
    for _ in range(rounds):  # 5 s of start-up rounds, one every HELLO_EVERY_S
        assert r.startup_step()
        clock[0] += robot_mod.HELLO_EVERY_S
    gaps = np.diff(port.sent)
    assert gaps[0] <= 2 * robot_mod.HELLO_EVERY_S + 1e-9  # the first hellos come a round or two apart
    assert np.all(np.diff(gaps) >= -1e-9) and gaps.max() <= robot_mod.READY_HELLO_EVERY_S + robot_mod.HELLO_EVERY_S
    assert len(port.sent) < rounds / 5  # one a round would be 250 in these 5 s
    assert gaps[-1] >= robot_mod.READY_HELLO_EVERY_S - 1e-9
