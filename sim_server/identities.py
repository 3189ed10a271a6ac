"""The run's sessions as the plant sees them: one per identity; a second session of one identity, or a session no run process owns, is reported.

Zenoh admits any certificate of the run's authority to a link and does not
tell the application which certificate a peer holds, so two processes with
agent 2's key are both let in. What the plant can see: every agent declares
a liveliness token naming its robot and its session's id
(:func:`etswarm.wire.keys.session`; only agent i's identity may declare
robot i's), and the plant lists the sessions linked to it. Two live sessions
of one robot are a **duplicate identity**; a session linked to the plant
that declared no robot is an **unknown session** (an insider that stays
quiet, or a foreign process of the same authority). Both are reported once,
after :data:`GRACE_S` (a crashed agent's session and its successor's may
overlap for a moment), in the log, the event log and ``summary.json``'s
``identities``. Pure bookkeeping: the plant feeds it tokens, peers and times.
"""

from __future__ import annotations

from dataclasses import dataclass, field

#: How long two sessions of one robot (or an unknown session) must last before they are reported [s].
GRACE_S = 2.0


@dataclass
class Identities:
    """Live sessions by robot, first sights, and what was reported (``duplicates``, ``unknown``)."""

    live: dict = field(default_factory=dict)  # robot label -> {zid: time first seen}
    peers_since: dict = field(default_factory=dict)  # zid of a peer without a token -> time first seen
    duplicates: list = field(default_factory=list)  # [{"robot", "sessions", "step"}]
    unknown: list = field(default_factory=list)  # [{"session", "step"}]
    _said: set = field(default_factory=set)

    def on_token(self, who: str, zid: str, present: bool, now: float) -> None:
        """A session token of robot ``who`` (its label, ``"3"``) and session ``zid`` appeared or vanished."""
        zids = self.live.setdefault(who, {})
        if present:
            zids.setdefault(zid, now)
            self.peers_since.pop(zid, None)
        else:
            zids.pop(zid, None)

    def check(self, peers, now: float, step: int) -> list[str]:
        """What is newly reportable, in words, given the session ids ``peers`` linked to the plant now."""
        said = []
        for who, zids in self.live.items():
            if len(zids) > 1 and now - sorted(zids.values())[1] >= GRACE_S and ("dup", who) not in self._said:
                self._said.add(("dup", who))
                sessions = sorted(zids)
                self.duplicates.append({"robot": who, "sessions": sessions, "step": int(step)})
                said.append(f"robot {who}'s identity is held by {len(sessions)} sessions at once "
                            f"({', '.join(sessions)}): its key is in another process's hands")
        known = {z for zids in self.live.values() for z in zids}
        peers = set(map(str, peers))
        for zid in peers - known:
            first = self.peers_since.setdefault(zid, now)
            if now - first >= GRACE_S and ("unknown", zid) not in self._said:
                self._said.add(("unknown", zid))
                self.unknown.append({"session": zid, "step": int(step)})
                said.append(f"a session that is no run process's ({zid}) is linked to the plant: a holder of a "
                            "run identity that declares no robot")
        for zid in list(self.peers_since):
            if zid not in peers:
                del self.peers_since[zid]
        return said

    def summary(self) -> dict:
        """``summary.json``'s ``identities``."""
        return {"duplicates": self.duplicates, "unknown_sessions": self.unknown}
