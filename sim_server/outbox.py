"""What the plant sends: each agent its tick (own position, in-neighbours' counts), init, stop, hello requests.

The messages go out through a *port*, three methods the plant's transport
gives (``put_state(i, payload)`` to 0-based agent i's state key,
``put_control(payload)`` to the run's control key, ``reaches(i)``: whether
agent i's state key has a subscriber), so the clocks run the same with Zenoh
or with a test's fake.
"""

from __future__ import annotations

import numpy as np

from etswarm.maths import graph as graphs
from etswarm.wire import layout, sizes, schema as wire


class Outbox:
    """Encodes and sends the plant's messages to the agents of ``scn`` through ``port``.

    ``presence.absent(i, step)`` tells whether 0-based robot i has no agent at ``step`` (nothing is sent
    to it): a :class:`sim_server.supervisor.Presence`. ``mirror`` (:class:`sim_server.mirror.Mirror`) gets a
    copy of each state for the observers. ``bodies`` (:class:`etswarm.engine.robots.Bodies`, robots that are
    not points): an init carries the robot's own state too, from which its agent's copy of it starts.
    """

    def __init__(self, scn, port, *, realtime: bool, presence, mirror=None, bodies=None):
        self.scn, self.port, self.presence, self.mirror = scn, port, presence, mirror
        self.bodies = bodies
        self.n = scn.n_robots
        self.realtime = realtime
        self.in_nb = [graphs.in_neighbours(scn.adjacency, i).tolist() for i in range(self.n)]  # 0-based
        # a shared channel (lockstep): each tick also says which frames the medium delivers on each in-link
        self.shared = scn.model.channel.kind == "shared"
        self.lay_state = [layout.state_layout(scn.dims, None if realtime else len(self.in_nb[i]),
                                              frames=len(self.in_nb[i]) if self.shared else None)
                          for i in range(self.n)]
        links = graphs.links(scn.adjacency)
        self.in_links = [np.flatnonzero(links[:, 1] == i) for i in range(self.n)]  # sender order, as in_nb
        net = scn.network
        self.down = net.down
        self.faults = bool(net.down.any())  # no crash fault: the per-agent checks are skipped
        self.sent = 0  # state-key messages sent

    def send(self, kind: str, step: int, x, counts, only: int | None = None, frames=None) -> None:
        """``kind`` (``state``, ``init`` or ``stop``) of ``step`` to every agent present (or 1-based ``only``),
        each with its own position from ``x`` (N, n) [m] and (lockstep) its in-neighbours' ``counts``; on a
        shared channel ``frames`` (E,), the stamp each link's frame delivered at ``step`` (-1: none)."""
        nxt = min(step + 1, self.scn.steps)
        faults = self.faults
        lean = self.realtime and kind == "state"  # realtime agents wait for nobody: no counts needed
        counts = counts.tolist()
        for i in range(self.n):
            if only is not None:
                if i + 1 != only:
                    continue
            elif faults and self.presence.absent(i, step):
                continue  # a crashed robot's agent is gone: nothing is sent to it
            # its agent dies before step k+1 (a crash fault): no trigger for k+1, then exit
            final = faults and kind == "state" and self.down[i, nxt] and not self.down[i, step]
            their = None if lean else [counts[j] for j in self.in_nb[i]]  # its in-neighbours' broadcasts so far
            mine = frames[self.in_links[i]].tolist() if self.shared and frames is not None else None
            if kind == "state" and not final:  # a tick: its fixed-width layout
                lay = self.lay_state[i]
                head = (0, step, step, x[i]) if lean else (0, step, step, x[i], their)
                payload = lay.encode(*head) if mine is None else lay.encode(*head, mine)
            else:
                meta = {} if lean else {"counts": their}
                if mine is not None and kind != "init":
                    meta["frames"] = mine
                if final:
                    meta["final"] = True
                if only is not None:
                    meta["count"] = counts[i]  # a fresh agent goes on numbering its broadcasts
                arrays = {"x": x[i]}
                if kind == "init" and self.bodies is not None:
                    arrays["z"] = self.bodies.z[i]
                payload = wire.encode(kind, 0, step, step, arrays, **meta)
            self.port.put_state(i, payload)
            self.sent += 1
            if self.mirror is not None:
                self.mirror.state(i, payload)

    def stop(self, step: int, counts, x=None, frames=None) -> None:
        """The stop of the last step (every agent reports and leaves), with each robot's position ``x`` (N, n)
        [m] there (the detector's last step uses it) and, on a shared channel, the frames delivered at it."""
        self.send("stop", step, np.zeros((self.n, self.scn.dims)) if x is None else x, counts, frames=frames)

    def ask_hello(self, robot: int, step: int) -> None:
        """Ask 1-based ``robot``'s agent to say hello on its estimate key (a fresh neighbour listens)."""
        self.port.put_state(robot - 1, wire.encode("hello", 0, step, step))

    def abort(self, reason: str) -> None:
        """Tell every process the run is over (control key)."""
        try:
            self.port.put_control(wire.encode("stop", 0, 0, 0, reason=reason[:sizes.MAX_REASON]))
        except Exception:  # the session may already be closing
            pass
