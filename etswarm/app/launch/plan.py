"""A launch's plan: the run id, ports, run folder, design quantities and every process's command line (docs/guide/launch.md).

``etswarm launch`` and ``scripts/launch_swarm.sh`` both come here, so the two
start exactly the same processes.
"""

from __future__ import annotations

import json
import shlex
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from etswarm import scenario
from etswarm.app import procargs
from etswarm.app.launch.ports import pick_ports, ports_needed
from etswarm.maths.analysis import design
from etswarm.outputs import runfolder
from etswarm.wire import acl, keys

@dataclass
class Plan:
    """Everything needed to start the processes of one run."""

    config: str
    scenario_args: list  # --trigger/--tasks/--set, passed to every process
    run_id: str
    port: int
    n_robots: int
    out: str
    lambda_m: float
    mu: float | None
    plant_args: list = field(default_factory=list)
    agent_args: list = field(default_factory=list)
    connect: list = field(default_factory=list)  # extra Zenoh endpoints the plant connects to
    rerun_url: str | None = None  # a live viewer every process streams to
    rerun_serve: bool = False  # the plant serves the recording, the agents stream to it
    rerun_save: str | None = None  # the merged recording (default OUT/recording.rrd; None with a live viewer)
    rerun_every: int | None = None
    rerun_off: bool = False
    restarts: list = field(default_factory=list)  # robots whose agent a crash fault restarts
    mode: str = "lockstep"  # or "realtime" (docs/guide/launch.md)
    credentials: str | None = None  # the run's identities (a private directory); None: --insecure
    dims: int = 2  # the scenario's (the recording's blueprint is 3-D for a 3-D run)
    deployment: object = None  # etswarm.app.hosts.Deployment: the processes on hosts in namespaces (--hosts)
    agents_per_process: int = 1  # robots each agent process runs ([deployment] agents_per_process)
    peers: dict = field(default_factory=dict)  # robot -> its graph neighbours (peer_links = "graph"); {}: a mesh

    @property
    def groups(self) -> list[list[int]]:
        """The robots of each agent process: each host's robots in order, :attr:`agents_per_process` at a
        time, never two hosts' robots in one process."""
        open_group: dict = {}  # host address -> its group still filling
        out: list[list[int]] = []
        for r in range(1, self.n_robots + 1):
            g = open_group.get(self.address(r))
            if g is None or len(g) == self.agents_per_process:
                g = open_group[self.address(r)] = []
                out.append(g)
            g.append(r)
        return out

    def address(self, who) -> str:
        """Where ``"plant"`` or 1-based robot ``who`` listens: its host's address, else loopback."""
        return self.deployment.address(who) if self.deployment is not None else "127.0.0.1"

    def on_host(self, who, cmd: list[str]) -> list[str]:
        """``cmd`` run on ``who``'s host (``ip netns exec``), or as it is without hosts."""
        return (self.deployment.prefix(who) + cmd) if self.deployment is not None else cmd

    @property
    def scheme(self) -> str:
        """The links' protocol: TLS with the run's identities, or plain TCP (``--insecure``)."""
        return "tls" if self.credentials else "tcp"

    def _security(self, who) -> list[str]:
        """``who``'s (``"plant"`` or a 1-based robot) own credentials folder, never the run's whole set."""
        if not self.credentials:
            return ["--insecure"]
        return ["--credentials", str(Path(self.credentials) / acl.role_of(who))]

    @property
    def rerun_parts(self) -> dict:
        """Per-process part files, merged into ``rerun_save`` when the run ends."""
        if not self.rerun_save or self.rerun_off:
            return {}
        d = Path(self.out) / "rerun"
        agents = range(1, self.n_robots + 1) if self.mode == "realtime" else ()  # (their latency and age)
        return {"plant": str(d / "plant.rrd"), **{i: str(d / f"agent-{i}.rrd") for i in agents}}

    def _viz_args(self, who, robots=()) -> list[str]:
        """The rerun flags of the plant (``who`` ``"plant"``) or of the agent process of ``robots``."""
        out = []
        if self.rerun_off or (who != "plant" and self.mode != "realtime"):  # (the plant logs the agents' reports)
            return out
        if who == "plant" and self.rerun_serve:
            out.append("--serve")
        elif self.rerun_url or self.rerun_serve:
            out += ["--connect", self.rerun_url or "rerun+http://127.0.0.1:9876/proxy"]
        for part in [who] if who == "plant" else robots:
            if part in self.rerun_parts:
                out += ["--rerun-part", self.rerun_parts[part]]
        if self.rerun_every:
            out += ["--rerun-every", str(self.rerun_every)]
        return out

    @property
    def parts_closed(self) -> str | None:
        """The file the plant creates once its part of the recording and its fresh agents' are complete: with
        every agent gone, the parts can be merged while the plant still writes its run folder."""
        return str(Path(self.out) / "rerun" / "parts-closed") if self.rerun_parts else None

    def merge_cmd(self) -> list[str] | None:
        if not self.rerun_parts:
            return None
        return [sys.executable, "-m", "viz", "merge", self.rerun_save, self.run_id, str(self.n_robots),
                str(self.dims), str(Path(self.out) / "rerun")]

    @property
    def observe_endpoint(self) -> str:
        """Where observers connect: the plant's mirror of the run (``etswarm/<run>/mirror/**``)."""
        return f"{self.scheme}/{self.address('plant')}:{self.port + self.n_robots + 1}"

    def plant_cmd(self) -> list[str]:
        cmd = [sys.executable, "-m", "sim_server", self.config, *self.scenario_args, "--run", self.run_id,
               "--listen", f"{self.scheme}/{self.address('plant')}:{self.port}", "--out", self.out, "--mode", self.mode,
               *self._security("plant"), *self.plant_args, "--observe", self.observe_endpoint, *self._viz_args("plant")]
        if self.parts_closed:
            cmd += ["--parts-closed", self.parts_closed]
        if self.restarts:  # the plant starts the fresh agents of crash faults with a restart
            cmds = {}
            for r in self.restarts:
                c = self.on_host(r, self.agent_cmd(r, fresh=True))
                if "--rerun-part" in c:
                    at = c.index("--rerun-part") + 1
                    c[at] = c[at].replace(".rrd", ".rejoined.rrd")
                cmds[str(r)] = c
            cmd += ["--agent-commands", json.dumps(cmds)]
        for c in self.connect:
            cmd += ["--connect", c]
        return cmd

    def agent_cmd(self, robot: int, *, fresh: bool = False) -> list[str]:
        """The command of the agent process of one robot; ``fresh``: a crash fault's restart, which links to
        every graph neighbour itself (with ``peer_links = "graph"``), since the links to its predecessor died."""
        return self.group_cmd([robot], fresh=fresh)

    def group_cmd(self, robots: list[int], *, fresh: bool = False) -> list[str]:
        """The command of the agent process of ``robots`` (a group, :attr:`groups`): each robot its own
        ``--listen`` port, its own ``--credentials`` folder and its own links."""
        cmd = [sys.executable, "-m", "agent", self.config, *self.scenario_args, "--id", procargs.robot_list(robots),
               "--run", self.run_id]
        for r in robots:
            cmd += ["--listen", f"{self.scheme}/{self.address(r)}:{self.port + r}"]
        cmd += ["--connect", f"{self.scheme}/{self.address('plant')}:{self.port}", "--mode", self.mode]
        cmd += [a for r in robots for a in self._security(r)] if self.credentials else ["--insecure"]
        for r in robots:  # one end of each graph link connects: the later robot, or a fresh agent to all its own
            cmd += [a for j in self.peers.get(r, ()) if fresh or j < r
                    for a in ("--link", f"{r}={self.scheme}/{self.address(j)}:{self.port + j}")]
        cmd += ["--lambda-m", repr(self.lambda_m), *self.agent_args, *self._viz_args("agent", robots)]
        if self.mu is not None:
            cmd += ["--mu", repr(self.mu)]
        return cmd


def make_plan(config, *, trigger=None, tasks=None, overrides=(), out=None, run_id=None, port=None, block=None,
              plant_args=(), agent_args=(), connect=(), rerun_url=None, rerun_serve=False, rerun_save=None,
              rerun_every=None, rerun_off=False, mode="lockstep", credentials=None,
              agents_per_process=None) -> Plan:
    """Validate the scenario, compute the design quantities once, choose run id, ports and run folder.

    ``block``: the :class:`PortBlock` the run holds; without it the ports are chosen free now (a plan for
    the shell script, which starts the processes itself); ``agents_per_process``: robots per agent process
    (default ``[deployment] agents_per_process``)."""
    scn = scenario.load(config, overrides=overrides, trigger=trigger, tasks=tasks)
    dsg = design(scn)
    dep = scn.model.deployment
    peers = {}
    if dep.peer_links == "graph":  # each robot's neighbours either way: the links its estimates travel
        a = scn.adjacency != 0
        peers = {i + 1: [int(j) + 1 for j in np.flatnonzero(a[i] | a[:, i])] for i in range(scn.n_robots)}
    run_id = keys.check_run_id(run_id) if run_id else keys.new_run_id()
    base = block.base if block is not None else pick_ports(port or procargs.DEFAULT_PORT, ports_needed(scn.n_robots),
                                                           explicit=port is not None)
    if out is None:
        out = str(runfolder.new_run_dir("runs", f"{scn.name}-{mode}"))
    sargs = []
    if trigger:
        sargs += ["--trigger", trigger]
    if tasks:
        sargs += ["--tasks", tasks]
    for o in overrides:
        sargs += ["--set", o]
    return Plan(config=str(config), scenario_args=sargs, run_id=run_id, port=base, n_robots=scn.n_robots,
                dims=scn.dims, out=str(out), lambda_m=dsg.lambda_M, mu=dsg.mu, plant_args=list(plant_args),
                agent_args=list(agent_args), connect=list(connect), rerun_url=rerun_url, rerun_serve=rerun_serve,
                rerun_save=rerun_save if (rerun_save or rerun_url or rerun_serve) else str(Path(out) / "recording.rrd"),
                rerun_every=rerun_every, rerun_off=rerun_off,
                restarts=[i + 1 for i in range(scn.n_robots) if scn.network.restart[i].any()], mode=mode,
                credentials=None if credentials is None else str(credentials),
                agents_per_process=agents_per_process or dep.agents_per_process, peers=peers)


def shell_plan(plan: Plan) -> str:
    """The plan as shell assignments, for ``scripts/launch_swarm.sh``."""
    lines = [f"RUN={shlex.quote(plan.run_id)}", f"PORT={plan.port}", f"N={plan.n_robots}",
             f"OUT={shlex.quote(plan.out)}", f"CRED_DIR={shlex.quote(plan.credentials or '')}",
             f"OBSERVE={shlex.quote(plan.observe_endpoint)}",
             f"PLANT_CMD=({' '.join(shlex.quote(c) for c in plan.plant_cmd())})"]
    groups = plan.groups
    lines.append(f"AGENT_PROCS={len(groups)}")
    for i, g in enumerate(groups, start=1):
        lines.append(f"AGENT_CMD_{i}=({' '.join(shlex.quote(c) for c in plan.group_cmd(g))})")
    merge = plan.merge_cmd()
    lines.append(f"MERGE_CMD=({' '.join(shlex.quote(c) for c in merge)})" if merge else "MERGE_CMD=()")
    return "\n".join(lines)
