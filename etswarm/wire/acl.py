"""Zenoh access control of a run, derived from its graph: who may send what to whom (docs/guide/launch.md, "Trust").

Every run process enforces its own rules on its own links (Zenoh ACL in peer
mode), with ``default_permission: "deny"`` and allow rules only: an explicit
deny would beat an allow, and a key must be included in a rule's key
expression to match it. Remote processes are told apart by the common name of
their certificate (:mod:`etswarm.wire.credentials`): ``plant``, ``agent-<i>``,
``observer``. Robots are numbered 1..N.

- agent i accepts puts on ``agent/j/estimate`` only from ``agent-j`` for j an
  in-neighbour of i, and on its own ``plant/i/state`` and the run's
  ``control`` only from ``plant``; it publishes only its own estimate (to its
  out-neighbours) and its own input (to the plant), and declares subscribers
  only on what it may receive;
- the plant accepts ``agent/i/input`` only from ``agent-i`` and sends
  ``plant/i/state`` only to ``agent-i``, the run's ``control`` to every agent;
- an ``observer`` gets nothing from the run's own sessions: it reads the
  plant's mirror (:mod:`sim_server.mirror`), whose session lets it subscribe
  and never lets anything in.

Pure data, no I/O: the processes put it in their Zenoh configuration.
"""

from __future__ import annotations

from etswarm.maths import graph as graphs
from etswarm.wire import keys

PLANT, OBSERVER = "plant", "observer"
LIVELINESS = ["liveliness_token", "declare_liveliness_subscriber", "liveliness_query", "reply"]


def agent_role(robot: int) -> str:
    """The common name of 1-based ``robot``'s agent."""
    return f"agent-{robot}"


def role_of(who) -> str:
    """The common name of ``"plant"``, ``"observer"`` or 1-based robot ``who``."""
    return who if who in (PLANT, OBSERVER) else agent_role(int(who))


def roles(n_robots: int) -> list[str]:
    """Every identity of a run of N robots."""
    return [PLANT, *(agent_role(i) for i in range(1, n_robots + 1)), OBSERVER]


class _Builder:
    def __init__(self):
        self.rules, self.subjects, self.policies = [], [], []
        self._subject_of = {}

    def allow(self, who: str, flow: str, messages: list[str], key_exprs: list[str]) -> None:
        """Allow ``messages`` on ``key_exprs`` flowing ``flow`` ("ingress": from ``who``; "egress": to it)."""
        if who not in self._subject_of:
            self._subject_of[who] = f"s{len(self.subjects)}"
            self.subjects.append({"id": self._subject_of[who], "cert_common_names": [who]})
        rid = f"r{len(self.rules)}"
        self.rules.append({"id": rid, "permission": "allow", "flows": [flow], "messages": list(messages),
                           "key_exprs": list(key_exprs)})
        self.policies.append({"rules": [rid], "subjects": [self._subject_of[who]]})

    def config(self) -> dict:
        return {"enabled": True, "default_permission": "deny", "rules": self.rules, "subjects": self.subjects,
                "policies": self.policies}


def for_process(scn, run: str, role: str) -> dict:
    """The ``access_control`` section of the Zenoh configuration of ``role``'s process in run ``run``."""
    b = _Builder()
    n = scn.n_robots
    if role == PLANT:
        for i in range(1, n + 1):
            a = agent_role(i)
            b.allow(a, "ingress", ["put"], [keys.input_(run, i)])
            b.allow(a, "egress", ["declare_subscriber"], [keys.input_(run, i)])
            b.allow(a, "egress", ["put"], [keys.state(run, i), keys.control(run)])
            b.allow(a, "ingress", ["declare_subscriber"], [keys.state(run, i), keys.control(run)])
            b.allow(a, "ingress", LIVELINESS, [keys.alive(run, i), keys.starting(run, i), keys.alive(run, "plant"),
                                               keys.sessions_of(run, i)])
            b.allow(a, "egress", LIVELINESS, [keys.alive(run, "plant"), keys.all_alive(run), keys.all_starting(run),
                                              keys.all_sessions(run)])
        return b.config()
    if role == OBSERVER:
        return b.config()  # (an observer's own session: it takes part in nothing of the run)
    robot = robot_of(role)
    if not 1 <= robot <= n:
        raise ValueError(f"{role!r} is not a role of a run of {n} robots")
    me = robot
    b.allow(PLANT, "ingress", ["put"], [keys.state(run, me), keys.control(run)])
    b.allow(PLANT, "egress", ["declare_subscriber"], [keys.state(run, me), keys.control(run)])
    b.allow(PLANT, "egress", ["put"], [keys.input_(run, me)])
    b.allow(PLANT, "ingress", ["declare_subscriber"], [keys.input_(run, me)])
    b.allow(PLANT, "egress", LIVELINESS, [keys.alive(run, me), keys.starting(run, me), keys.alive(run, "plant"),
                                          keys.sessions_of(run, me)])
    b.allow(PLANT, "ingress", LIVELINESS, [keys.alive(run, "plant"), keys.all_alive(run), keys.all_starting(run),
                                           keys.all_sessions(run)])
    for j in graphs.in_neighbours(scn.adjacency, me - 1) + 1:
        b.allow(agent_role(int(j)), "ingress", ["put"], [keys.estimate(run, int(j))])
        b.allow(agent_role(int(j)), "egress", ["declare_subscriber"], [keys.estimate(run, int(j))])
    for o in graphs.out_neighbours(scn.adjacency, me - 1) + 1:
        b.allow(agent_role(int(o)), "egress", ["put"], [keys.estimate(run, me)])
        b.allow(agent_role(int(o)), "ingress", ["declare_subscriber"], [keys.estimate(run, me)])
    return b.config()


def for_mirror(run: str) -> dict:
    """The ``access_control`` of the plant's observer session: observers may subscribe and get the mirror;
    nothing comes in."""
    b = _Builder()
    b.allow(OBSERVER, "ingress", ["declare_subscriber"], ["**"])  # whatever they ask for, they get only:
    b.allow(OBSERVER, "egress", ["put"], [keys.all_mirror(run)])
    return b.config()


def robot_of(role: str) -> int:
    """The 1-based robot of an ``agent-<i>`` role (0 if it is none)."""
    head, _, tail = role.partition("-")
    return int(tail) if head == "agent" and tail.isdigit() else 0
