"""Start a distributed run: the plant server and one agent process per robot (SPEC §6).

Process management only (no math, no transport): ``etswarm launch`` and
``scripts/launch_swarm.sh`` both come here for the plan (run id, ports,
design quantities), so the two start exactly the same processes.
"""

from __future__ import annotations

import json
import logging
import os
import shlex
import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from urllib.parse import quote

from etswarm.wire import keys
from etswarm.app import procargs
from etswarm.outputs import runfolder
from etswarm import scenario
from etswarm.maths.analysis import design
from etswarm.errors import EtswarmError

logger = logging.getLogger(__name__)

PORT_LIMIT = 32768  # stay below the ephemeral range
PORT_STEP = 100
LOCK_DIR = Path(os.environ.get("XDG_RUNTIME_DIR") or "/tmp") / "etswarm-ports"


class PortTaken(EtswarmError):
    """A run process found its listen port taken (by another program) after the plan chose it."""

    def __init__(self, port: int, who: str):
        super().__init__(f"port {port} ({who}) was taken by another program")
        self.port, self.who = port, who


def port_free(port: int, host: str = "127.0.0.1") -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((host, port))
        except OSError:
            return False
    return True


class PortBlock:
    """A block of loopback ports held for one run: a lock file per block (``flock``) keeps concurrent
    launches of this machine off each other's blocks; the ports themselves are bound by the run's
    processes (a program that takes one meanwhile makes the launch move to another block)."""

    def __init__(self, base: int, count: int, fd: int | None):
        self.base, self.count, self.fd = base, count, fd

    @staticmethod
    def take(base: int, count: int, *, explicit: bool = False, skip=()) -> "PortBlock":
        """The first block at ``base`` or above (steps of :data:`PORT_STEP`) that no other launch holds and
        whose ports are free now; with ``explicit`` only ``base`` itself."""
        if not 1024 <= base <= 65535 - count:
            raise EtswarmError(f"port {base}: a run of {count - 1} agents needs ports {base}..{base + count - 1}, "
                               "between 1024 and 65535")
        candidates = [base] if explicit else range(base, PORT_LIMIT - count, PORT_STEP)
        for b in candidates:
            if b in skip:
                continue
            fd = _lock(b)
            if fd is None and not explicit:
                continue  # another launch holds it
            if all(port_free(b + i) for i in range(count)):
                if b != base:
                    print(f"etswarm: port {base} is taken (another run?); using ports {b}..{b + count - 1}",
                          file=sys.stderr)
                return PortBlock(b, count, fd)
            if fd is not None:
                os.close(fd)
        if explicit:
            taken = next(i for i in range(count) if not port_free(base + i))
            raise EtswarmError(f"port {base + taken} ({port_role(taken, count)}) is taken on 127.0.0.1")
        raise EtswarmError(f"no free block of {count} loopback ports found above {base}")

    def release(self) -> None:
        if self.fd is not None:
            os.close(self.fd)
            self.fd = None


def port_role(offset: int, count: int) -> str:
    """Whose port ``base + offset`` is in a block of ``count`` (:func:`ports_needed`)."""
    if offset == 0:
        return "the plant's"
    return "the observers'" if offset == count - 1 else f"agent {offset}'s"


def _lock(base: int) -> int | None:
    """An exclusive lock on the block at ``base`` (its file descriptor), or None if another process holds it."""
    import fcntl

    try:
        LOCK_DIR.mkdir(parents=True, exist_ok=True)
        fd = os.open(LOCK_DIR / f"{base}.lock", os.O_RDWR | os.O_CREAT, 0o600)
    except OSError:
        return None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        os.close(fd)
        return None
    return fd


def pick_ports(base: int, count: int, *, explicit: bool = False) -> int:
    """A base port such that ``base .. base+count-1`` are free on loopback now (no lock held: the shell
    script's plan)."""
    block = PortBlock.take(base, count, explicit=explicit)
    block.release()
    return block.base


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
    mode: str = "lockstep"  # or "realtime" (SPEC §6)
    credentials: str | None = None  # the run's identities (a private directory); None: --insecure
    dims: int = 2  # the scenario's (the recording's blueprint is 3-D for a 3-D run)
    deployment: object = None  # etswarm.app.hosts.Deployment: the processes on hosts in namespaces (--hosts)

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

    def _security(self) -> list[str]:
        return ["--credentials", self.credentials] if self.credentials else ["--insecure"]

    @property
    def rerun_parts(self) -> dict:
        """Per-process part files, merged into ``rerun_save`` when the run ends."""
        if not self.rerun_save or self.rerun_off:
            return {}
        d = Path(self.out) / "rerun"
        agents = range(1, self.n_robots + 1) if self.mode == "realtime" else ()  # (their latency and age)
        return {"plant": str(d / "plant.rrd"), **{i: str(d / f"agent-{i}.rrd") for i in agents}}

    def _viz_args(self, who) -> list[str]:
        out = []
        if self.rerun_off or (who != "plant" and self.mode != "realtime"):  # (the plant logs the agents' reports)
            return out
        if who == "plant" and self.rerun_serve:
            out.append("--serve")
        elif self.rerun_url or self.rerun_serve:
            out += ["--connect", self.rerun_url or "rerun+http://127.0.0.1:9876/proxy"]
        if who in self.rerun_parts:
            out += ["--rerun-part", self.rerun_parts[who]]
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
               *self._security(), *self.plant_args, "--observe", self.observe_endpoint, *self._viz_args("plant")]
        if self.parts_closed:
            cmd += ["--parts-closed", self.parts_closed]
        if self.restarts:  # the plant starts the fresh agents of crash faults with a restart
            cmds = {}
            for r in self.restarts:
                c = self.on_host(r, self.agent_cmd(r))
                if "--rerun-part" in c:
                    at = c.index("--rerun-part") + 1
                    c[at] = c[at].replace(".rrd", ".rejoined.rrd")
                cmds[str(r)] = c
            cmd += ["--agent-commands", json.dumps(cmds)]
        for c in self.connect:
            cmd += ["--connect", c]
        return cmd

    def agent_cmd(self, robot: int) -> list[str]:
        cmd = [sys.executable, "-m", "agent", self.config, *self.scenario_args, "--id", str(robot),
               "--run", self.run_id, "--listen", f"{self.scheme}/{self.address(robot)}:{self.port + robot}",
               "--connect", f"{self.scheme}/{self.address('plant')}:{self.port}", "--mode", self.mode,
               *self._security(),
               "--lambda-m", repr(self.lambda_m),
               *self.agent_args,
               *self._viz_args(robot)]
        if self.mu is not None:
            cmd += ["--mu", repr(self.mu)]
        return cmd


EXIT_PORT_TAKEN = procargs.EXIT_PORT_TAKEN
VIEWER_URL = procargs.VIEWER_URL


def spawn_viewer() -> bool:
    """Start a rerun viewer for this machine's runs (``python -m viz spawn``); True once it accepts
    connections."""
    return subprocess.run([sys.executable, "-m", "viz", "spawn"], env=procargs.child_env()).returncode == 0


WEB_PORT = 9090  # where --serve-web hosts the web viewer (or the next free port)
WEB_GRPC_PORT = 9877  # and the gRPC server the run's processes stream to (9876 is a native viewer's)


@dataclass
class WebViewer:
    """rerun's web viewer and the gRPC server behind it, serving a run to browsers (``--serve-web``)."""

    proc: subprocess.Popen
    bind: str
    grpc_url: str  # what the run's processes stream to
    url: str  # what a browser opens

    def stop(self) -> None:
        _stop([self.proc], signal.SIGTERM, 5.0)
        _stop([self.proc], signal.SIGKILL, 2.0)


def _free_from(port: int, host: str) -> int:
    while not port_free(port, host):
        port += 1
    return port


def serve_web(bind: str = "127.0.0.1") -> WebViewer:
    """Start rerun's web viewer and its gRPC server on ``bind`` (``rerun --serve-web --bind``; rerun's own
    default would be every interface); returns once both accept connections."""
    host = "127.0.0.1" if bind in ("0.0.0.0", "::") else bind
    grpc = _free_from(WEB_GRPC_PORT, bind)
    web = _free_from(WEB_PORT if WEB_PORT != grpc else WEB_PORT + 1, bind)
    cmd = [sys.executable, "-m", "rerun", "--serve-web", "--bind", bind, "--port", str(grpc),
           "--web-viewer-port", str(web)]
    proc = subprocess.Popen(cmd, env=procargs.child_env(), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)  # (its own session: a Ctrl-C of the run does not end it)
    grpc_url = f"rerun+http://{host}:{grpc}/proxy"
    viewer = WebViewer(proc, bind, grpc_url, f"http://{host}:{web}/?url={quote(grpc_url, safe='')}")
    deadline = time.monotonic() + 30.0
    while not all(_accepts(host, p) for p in (grpc, web)):
        if proc.poll() is not None or time.monotonic() > deadline:
            viewer.stop()
            raise EtswarmError(f"the web viewer did not start on {bind} (ports {grpc}, {web})")
        time.sleep(0.1)
    return viewer


def _accepts(host: str, port: int) -> bool:
    try:
        with socket.create_connection((host, port), timeout=0.5):
            return True
    except OSError:
        return False


def record_run(run_dir, *, save: str, connect: str | None = None, spawn: bool = False, serve: bool = False,
               headless: bool = False, every: int | None = None) -> subprocess.Popen:
    """Start the process that makes a batch run's recording from its run folder (``python -m viz record``)."""
    cmd = [sys.executable, "-m", "viz", "record", str(run_dir), "--save", str(save)]
    if connect:
        cmd += ["--connect", VIEWER_URL if connect == "default" else connect]
    cmd += ["--spawn"] * spawn + ["--serve"] * serve + ["--headless"] * headless
    if every:
        cmd += ["--rerun-every", str(every)]
    return subprocess.Popen(cmd, env=procargs.child_env())


def ports_needed(n_robots: int) -> int:
    """The ports of a run: the plant's, one per agent, and the observers' endpoint."""
    return n_robots + 2


def make_plan(config, *, trigger=None, tasks=None, overrides=(), out=None, run_id=None, port=None, block=None,
              plant_args=(), agent_args=(), connect=(), rerun_url=None, rerun_serve=False, rerun_save=None,
              rerun_every=None, rerun_off=False, mode="lockstep", credentials=None) -> Plan:
    """Validate the scenario, compute the design quantities once, choose run id, ports and run folder.

    ``block``: the :class:`PortBlock` the run holds; without it the ports are chosen free now (a plan for
    the shell script, which starts the processes itself)."""
    scn = scenario.load(config, overrides=overrides, trigger=trigger, tasks=tasks)
    dsg = design(scn)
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
                credentials=None if credentials is None else str(credentials))


class _Placeholders:
    """A deployment on real machines for :func:`deployment_guide`: each host's address as a shell variable."""

    def __init__(self, layout: dict, plant_host: str):
        self.layout, self.plant_host = layout, plant_host

    def var(self, name: str) -> str:
        return "PLANT_HOST" if name == "p" else f"HOST_{name}"

    def host_of(self, robot: int) -> str:
        return next(n for n, robots in self.layout.items() if robot in robots)

    def address(self, who) -> str:
        return "$" + self.var(self.plant_host if who == "plant" else self.host_of(who))

    def prefix(self, who) -> list:
        return []


def deployment_guide(config, scn, hosts_spec, plan_kw: dict, *, insecure: bool = False) -> str:
    """``etswarm launch --plan --hosts K``: for real machines, what to run where (README "Deployment")."""
    from etswarm.app import hosts

    layout, plant_host = hosts.plan_hosts(scn.n_robots, hosts_spec, scn.model.deployment.plant)
    kw = {k: v for k, v in plan_kw.items() if k not in ("rerun_url", "rerun_serve")}
    plan = make_plan(config, out="run", port=procargs.DEFAULT_PORT, credentials=None if insecure else "creds",
                     **kw)
    where = _Placeholders(layout, plant_host)
    plan.deployment = where
    names = [n for n in layout if n != "p"]
    variables = (["PLANT_HOST"] if plant_host == "p" else []) + [where.var(n) for n in names]
    q = shlex.quote
    lines = [f"# etswarm on real machines: {config}, {scn.n_robots} robots on {len(names)} hosts, the plant "
             + ("on a host of its own" if plant_host == "p" else "on host 1") + f"; run id {plan.run_id}",
             "# 0. set each host's address (one every machine can reach), on every machine:",
             *[f"{v}=192.0.2.{i + 1}   # change me" for i, v in enumerate(variables)]]
    if plant_host != "p":
        lines.append("PLANT_HOST=$HOST_1")
    if not insecure:
        lines += ["# 1. on one machine: the run's identities, valid for every host's address",
                  f"etswarm credentials {q(str(config))} --out creds "
                  + " ".join(f"--host ${v}" for v in variables),
                  "# 2. copy to each machine its own set only: creds/ca.pem and, for the plant, creds/plant.pem and",
                  "#    creds/plant.key; for agent i, creds/agent-i.pem and creds/agent-i.key (and the scenario file)"]
    ports = f"{plan.port} (plant), {plan.port + 1}..{plan.port + scn.n_robots} (agent i: {plan.port}+i), "             f"{plan.port + scn.n_robots + 1} (observers)"
    lines += ["# 3. clocks: run chrony or PTP on every machine; realtime latency and information age compare send",
              "#    and receive times of different machines (lockstep needs no common clock)",
              f"# 4. firewall: let TCP in on {ports}",
              "# 5. start the plant first, then the agents, each on its host:"]
    lines.append(f"# on {'the plant host' if plant_host == 'p' else 'host 1'} ($PLANT_HOST):")
    plant = [a for a in plan.plant_cmd()[2:] if a != "--verdict-by-launcher"]  # (no launcher: it says it)
    lines.append(" ".join(q(a) if not a.startswith(("tls/$", "tcp/$")) else a for a in ["python", "-m", *plant]))
    for n in names:
        lines.append(f"# on host {n} (${where.var(n)}):")
        for r in layout[n]:
            lines.append(" ".join(q(a) if not a.startswith(("tls/$", "tcp/$")) else a
                                  for a in ["python", "-m", *plan.agent_cmd(r)[2:]]) + " &")
    lines += ["# 6. check the mesh came up: the plant's progress bar starts once every agent is in; an agent",
              "#    that cannot reach the plant says so and exits 2; `ss -tn state established '( sport = :"
              f"{plan.port} )'` on the plant host lists one link per agent"]
    return "\n".join(lines)


def shell_plan(plan: Plan) -> str:
    """The plan as shell assignments, for ``scripts/launch_swarm.sh``."""
    lines = [f"RUN={shlex.quote(plan.run_id)}", f"PORT={plan.port}", f"N={plan.n_robots}",
             f"OUT={shlex.quote(plan.out)}", f"CRED_DIR={shlex.quote(plan.credentials or '')}",
             f"OBSERVE={shlex.quote(plan.observe_endpoint)}",
             f"PLANT_CMD=({' '.join(shlex.quote(c) for c in plan.plant_cmd())})"]
    for i in range(1, plan.n_robots + 1):
        lines.append(f"AGENT_CMD_{i}=({' '.join(shlex.quote(c) for c in plan.agent_cmd(i))})")
    merge = plan.merge_cmd()
    lines.append(f"MERGE_CMD=({' '.join(shlex.quote(c) for c in merge)})" if merge else "MERGE_CMD=()")
    return "\n".join(lines)


def _stop(procs, sig, timeout):
    for p in procs:
        if p.poll() is None:
            try:
                os.killpg(p.pid, sig)
            except ProcessLookupError:
                pass
    deadline = time.monotonic() + timeout
    for p in procs:
        try:
            p.wait(max(0.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            pass


def run(plan: Plan, *, env=None) -> int:
    """Start the plant and the agents, wait for the plant, leave no process behind. Returns the plant's status.

    Raises :class:`PortTaken` when a process found its port taken before the run began (the caller takes
    another block); a plant that dies without writing its run folder (``kill -9``) leaves one written here,
    marked incomplete, and the status 1.
    """
    env = procargs.child_env(env)
    plant = subprocess.Popen(plan.on_host("plant", plan.plant_cmd()), env=env, start_new_session=True)
    agents = []
    merge, merging = plan.merge_cmd(), None
    closed = Path(plan.parts_closed) if plan.parts_closed else None
    taken = None
    try:
        for i in range(1, plan.n_robots + 1):
            agents.append(subprocess.Popen(plan.on_host(i, plan.agent_cmd(i)), env=env, start_new_session=True))
        status = None
        while status is None:
            try:
                status = plant.wait(0.2)
            except subprocess.TimeoutExpired:
                pass
            if closed and merging is None and closed.exists() and all(a.poll() is not None for a in agents):
                # every part is complete while the plant still writes its run folder: merge meanwhile
                # (a session of its own: a Ctrl-C now must not cut the recording short)
                merging = subprocess.Popen(merge, env=env, start_new_session=True)
            for i, a in enumerate(agents, start=1):
                if status is None and a.poll() in (2, procargs.EXIT_PORT_TAKEN):
                    # an agent that cannot even start (bad endpoint, port taken) never joins: end the run now.
                    # (An agent that dies later is the plant's to notice, by liveliness, and to record.)
                    if a.returncode == procargs.EXIT_PORT_TAKEN:
                        taken = PortTaken(plan.port + i, f"agent {i}'s")
                        _stop([plant], signal.SIGKILL, 5.0)  # nothing ran yet: nothing to save
                    else:
                        print(f"etswarm: agent {i} could not start (status 2); stopping the run", file=sys.stderr)
                        _stop([plant], signal.SIGTERM, 15.0)
                    status = plant.poll() or 1
                    break
        if status == procargs.EXIT_PORT_TAKEN:
            taken = PortTaken(plan.port, "the plant's or the observers'")
        # the plant told the agents to stop; give them a moment, then make sure
        deadline = time.monotonic() + 5.0
        for a in agents:
            try:
                a.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                pass
        if taken is None and status < 0 and not (Path(plan.out) / "summary.json").exists():
            return _plant_died(plan, -status)
        return status
    except KeyboardInterrupt:
        signal.signal(signal.SIGINT, signal.SIG_IGN)  # a second Ctrl-C must not cut the stopping short
        print("etswarm: interrupted: stopping the run (the plant writes what it has)", file=sys.stderr)
        _stop([plant], signal.SIGTERM, 15.0)
        if plant.returncode is not None and plant.returncode < 0 and not (Path(plan.out) / "summary.json").exists():
            _plant_died(plan, -plant.returncode)
        return 130
    finally:
        _stop(agents, signal.SIGTERM, 3.0)
        _stop([plant, *agents], signal.SIGKILL, 2.0)
        if taken is not None:
            if merging is not None:
                merging.kill()
        elif merging is not None:
            merging.wait()
        elif merge:
            subprocess.run(merge, env=env)
        if taken is not None:
            raise taken


def _plant_died(plan: Plan, signum: int) -> int:
    """The plant died without writing its run folder: write what can be known (its config and a summary
    marked incomplete, no steps) so the folder is a readable run folder, say so in one line, status 1."""
    from etswarm.engine.record import Recorder

    try:
        name = signal.Signals(signum).name
    except ValueError:
        name = f"signal {signum}"
    error = f"plant died (killed by {name})"
    try:
        sets = [plan.scenario_args[i + 1] for i, a in enumerate(plan.scenario_args) if a == "--set"]
        opt = dict(zip(plan.scenario_args[::2], plan.scenario_args[1::2]))
        scn = scenario.load(plan.config, overrides=sets, trigger=opt.get("--trigger"), tasks=opt.get("--tasks"))
        res = Recorder(scn, design(scn)).result(complete=False, wall_time_s=0.0)
        runfolder.write(res, plan.out, plots=False,
                        extra_summary={"mode": plan.mode, "run_id": plan.run_id, "error": error, "missing_agents": []})
    except Exception as exc:  # the folder is a courtesy; the message is what matters
        logger.warning("could not write the run folder of a dead plant: %s", exc)
    print(f"etswarm: {error}; the run folder {plan.out} has its config and a summary marked incomplete",
          file=sys.stderr)
    return 1
