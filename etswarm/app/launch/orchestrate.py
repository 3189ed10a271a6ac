"""A whole launch: check the scenario and the options, issue the identities, hold ports, make the hosts, run the
plan, retry on a taken port, clean up (``etswarm launch`` and :func:`etswarm.launch`)."""

from __future__ import annotations

import dataclasses
import json
import logging
import signal
import sys
import time
from pathlib import Path

from etswarm import scenario
from etswarm.app import background, procargs
from etswarm.app.launch import plan as plans
from etswarm.app.launch import ports, supervise, viewers
from etswarm.errors import EtswarmError, PortTaken

logger = logging.getLogger(__name__)

AGENT_TIMEOUT_MARGIN_S = 10.0  # an agent waits this much longer for the plant than the plant for an agent
LAUNCH_ATTEMPTS = 8  # port blocks tried when other programs take ports
LAUNCH_TICKS_PER_S = 1000.0  # a launched run's pace, roughly, for announcing long ones


def _stderr(text: str, *, err: bool = True) -> None:
    print(text, file=sys.stderr if err else sys.stdout, flush=True)


@dataclasses.dataclass
class LaunchOptions:
    """What a launch is asked to do (the options of ``etswarm launch``, by the same names)."""

    config: str
    trigger: str | None = None
    tasks: str | None = None
    overrides: list = dataclasses.field(default_factory=list)
    out: str | None = None
    run: str | None = None  # the run id
    port: int | None = None
    mode: str = "lockstep"
    no_realtime_priority: bool = False
    agent_timeout: float | None = None  # [s]; None: [deployment] agent_timeout_s
    hosts: object = None  # K, or [deployment] hosts
    agents_per_process: int | None = None  # None: [deployment] agents_per_process
    quiet: bool = False
    no_plots: bool = False
    wait: bool = False  # the figures drawn before returning (else in the background: etswarm.app.background)
    format: list = dataclasses.field(default_factory=lambda: ["png"])
    print_plan: bool = False
    insecure: bool = False
    keep_credentials: bool = False
    observer_credentials: str | None = None
    connect: list = dataclasses.field(default_factory=list)  # Zenoh endpoints the plant connects to
    rerun_connect: str | None = None
    save: str | None = None
    serve: bool = False
    headless: bool = False
    spawn: bool = False
    rerun_every: int | None = None
    no_rerun: bool = False
    serve_web: str | None = None
    view_agent: str | None = None

    @classmethod
    def of(cls, args) -> "LaunchOptions":
        """The options of a parsed ``etswarm launch`` command line."""
        return cls(**{f.name: getattr(args, f.name) for f in dataclasses.fields(cls) if hasattr(args, f.name)})


def launch(o: LaunchOptions, *, say=_stderr) -> int:
    """Run the launch ``o`` to its end; returns the plant's exit status (0: the run is complete). ``say(text,
    err=True)`` tells the user what happens (the command line prints it)."""
    from etswarm.outputs import runfolder

    if o.out and not o.print_plan:
        runfolder.fresh_out(o.out)
    scn = scenario.load(o.config, overrides=o.overrides, trigger=o.trigger, tasks=o.tasks)
    scenario.require_link_model(scn, hosts=(o.hosts if o.hosts is not None else scn.model.deployment.hosts) is not None)
    if scn.trigger.kind not in scenario.TRIGGER_KINDS:  # a plug-in that does not compile: said before any process
        from etswarm.engine import triggers

        triggers.compiled(scn.trigger.kind, scn.trigger_dir)
    if scn.model.robots.model != "single_integrator":  # (the same for a robot model)
        from etswarm.engine import robots

        robots.setup(scn)
    dep_model = scn.model.deployment
    hosts_spec = o.hosts if o.hosts is not None else dep_model.hosts
    real = [f for f in scn.model.faults if f.kind in scenario.HOST_FAULTS]
    if real and hosts_spec is None:
        raise EtswarmError(f"faults: {real[0].kind} happens to real links between hosts: give --hosts K (or "
                           "[deployment] hosts)")
    if hosts_spec is not None and not o.print_plan:
        from etswarm.app import hosts

        hosts.require_admin()
        hosts.plan_hosts(scn.n_robots, hosts_spec, dep_model.plant)  # (a wrong layout is said now)
    if o.agents_per_process is not None and not (isinstance(o.agents_per_process, int)
                                                 and 1 <= o.agents_per_process <= procargs.GROUP_MAX):
        raise EtswarmError(f"agents_per_process must be a whole number 1..{procargs.GROUP_MAX}, got "
                           f"{o.agents_per_process!r}")
    agent_timeout = o.agent_timeout if o.agent_timeout is not None else dep_model.agent_timeout_s
    plant_args = ["--agent-timeout", str(agent_timeout), "--format", ",".join(o.format), "--verdict-by-launcher"]
    plant_args += ["--no-realtime-priority"] * o.no_realtime_priority + ["--quiet"] * o.quiet
    # the figures are drawn after the run by a detached process, as for simulate, unless asked to wait
    later = not (o.no_plots or o.print_plan or background.wanted_wait(o.wait))
    plant_args += ["--no-plots"] * (o.no_plots or later)
    # an agent waits longer for the plant than the plant for an agent: the plant decides who is missing
    agent_args = ["--timeout", str(agent_timeout + AGENT_TIMEOUT_MARGIN_S)]
    agent_args += ["--no-realtime-priority"] * o.no_realtime_priority
    if o.rerun_every is not None and o.rerun_every < 1:
        raise EtswarmError(f"--rerun-every must be >= 1, got {o.rerun_every}")
    if o.view_agent is not None:  # the plant logs the agents' estimates: I checked against the team now, for
        procargs.view_agents(o.view_agent, scn.n_robots)  # a launch and for the shell script's plan alike
        plant_args += ["--view-agent", str(o.view_agent)]
    url = o.rerun_connect
    if o.spawn and not o.print_plan:
        url = url or "default"
        if not viewers.spawn_viewer():  # one viewer for every process of the run
            say("etswarm: the rerun viewer did not start; the run goes on without it")
            url = None
    plan_kw = dict(trigger=o.trigger, tasks=o.tasks, overrides=o.overrides, run_id=o.run, plant_args=plant_args,
                   agent_args=agent_args, connect=o.connect,
                   rerun_url=None if url is None else (viewers.VIEWER_URL if url == "default" else url),
                   rerun_serve=o.serve, rerun_save=o.save, rerun_every=o.rerun_every, rerun_off=o.no_rerun,
                   mode=o.mode, agents_per_process=o.agents_per_process)
    if o.insecure:
        say("etswarm: --insecure: plain TCP links, no identities, no access control: any process that reaches an "
            "endpoint reads and writes the run")
    elif any(not str(c).startswith("tls/") for c in o.connect):
        raise EtswarmError(f"--connect {o.connect[0]}: a secure run links over tls/ only (or give --insecure)")
    if o.print_plan and hosts_spec is not None:  # the commands for real machines, one host at a time
        from etswarm.app.launch import deployment

        say(deployment.deployment_guide(o.config, scn, hosts_spec, plan_kw, insecure=o.insecure), err=False)
        return 0
    if o.print_plan:  # (the shell script removes the credentials when the run ends: this process does not)
        cred = None if o.insecure else issue(scn, owned=False)
        plan = plans.make_plan(o.config, out=o.out, port=o.port, credentials=cred, **plan_kw)
        if cred is not None:
            observer_set(cred, cred / "observer", plan)
        say(plans.shell_plan(plan), err=False)
        return 0
    previous = signal.signal(signal.SIGTERM, _raise_interrupt) if _main_thread() else None
    announce(scn, ticks_per_s=LAUNCH_TICKS_PER_S, say=say)
    viewer = viewers.web_viewer(o.serve_web, no_rerun=o.no_rerun, say=say)
    if viewer is not None:
        plan_kw["rerun_url"] = viewer.grpc_url
    from etswarm.wire import credentials

    credentials.cleanup()  # what killed launches left
    cred = None if o.insecure else issue(scn, owned=not o.keep_credentials)
    try:
        status = _attempts(o, scn, plan_kw, cred, hosts_spec, real, say, later)
        if viewer is not None:
            viewers.keep_serving(viewer, say=say)
        return status
    finally:
        if viewer is not None:
            viewer.stop()
        if cred is not None and not o.keep_credentials:
            credentials.remove(cred)
        elif cred is not None:
            credentials.keep(cred)
            say(f"etswarm: the run's credentials are kept in {cred}")
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)


def _main_thread() -> bool:
    import threading

    return threading.current_thread() is threading.main_thread()


def _raise_interrupt(*_):
    raise KeyboardInterrupt


def announce(scn, *, ticks_per_s=None, say=_stderr) -> None:
    """Say how long a long run will take (and how much memory), before it starts."""
    from etswarm import resources

    line = resources.announcement(scn, ticks_per_s=ticks_per_s)
    if line:
        say(f"etswarm: {line}")


def issue(scn, *, owned: bool = True):
    """The run's identities, one folder per process, in a fresh private directory; ``owned``: this launcher
    removes it (and if it dies first, the run's processes do)."""
    from etswarm.wire import acl, credentials

    t0 = time.perf_counter()
    cred = credentials.private_dir(owned=owned)
    credentials.issue(cred, acl.roles(scn.n_robots))
    logger.info("issued %d certificates in %.3f s", scn.n_robots + 2, time.perf_counter() - t0)
    return cred


def observer_set(cred, where, plan) -> Path:
    """An observer's credentials and session file for ``plan``'s run at ``where``."""
    from etswarm.wire import credentials

    credentials.copy_role(cred, where, "observer")
    return credentials.observer_session(where, plan.observe_endpoint, Path(where) / "observer.json5")


def _hosts(spec, real, scn, plan):
    """``--hosts``: the run's hosts (``spec``, as :func:`etswarm.app.hosts.plan_hosts` takes it) in network
    namespaces, its processes placed on them and the plant told the real faults ``real``; None without hosts."""
    from etswarm.app import hosts

    if spec is None:
        return None
    dm = scn.model.deployment
    dep = hosts.create(plan.run_id, scn.n_robots, spec, plant=dm.plant, rate=dm.links.rate, limit=dm.links.limit)
    plan.deployment = dep
    try:
        if real:
            plan.plant_args = [*plan.plant_args, "--host-faults", json.dumps(dep.fault_commands(real, scn.dt))]
    except BaseException:
        dep.remove()
        raise
    return dep


def _hosts_done(dep, plan) -> None:
    """After a run on hosts: what each host's link carried (the kernel's counters) into ``summary.json``'s
    ``hosts``, beside the model's message counts; then every namespace and link is removed."""
    from etswarm.outputs import runfolder

    try:
        counters = dep.counters()
        path = Path(plan.out) / "summary.json"
        if path.exists():
            summary = json.loads(path.read_text())
            plant = summary.get("hosts") or {}  # the plant's part: the real faults it applied
            runfolder.update_summary(plan.out, hosts={
                "layout": dep.describe(), "links": counters,
                "model_messages": (summary.get("network") or {}).get("totals")
                or {"broadcasts": summary.get("broadcasts_total")},
                "faults": plant.get("faults", [])})
    finally:
        dep.remove()


def _attempts(o, scn, plan_kw, cred, hosts_spec, real, say, later=False) -> int:
    out, skip = o.out, set()
    for _attempt in range(LAUNCH_ATTEMPTS):
        block = ports.PortBlock.take(o.port or procargs.DEFAULT_PORT, ports.ports_needed(scn.n_robots),
                                     explicit=o.port is not None, skip=skip)
        dep = None
        try:
            plan = plans.make_plan(o.config, out=out, block=block, credentials=cred, **plan_kw)
            dep = _hosts(hosts_spec, real, scn, plan)
            say(f"etswarm: run {plan.run_id}: plant on {plan.scheme}/{plan.address('plant')}:{plan.port}, "
                f"{plan.n_robots} agents" + (f" on {len(dep.hosts) - (dep.plant_host == 'p')} hosts (network "
                                             f"namespaces {dep.tag})" if dep else ""))
            if cred is not None:
                where = Path(o.observer_credentials) if o.observer_credentials else Path(cred) / "observer"
                session = observer_set(cred, where, plan)
                say(f"etswarm: observers: zenoh.Config.from_file({str(session)!r}), then subscribe to "
                    f"etswarm/{plan.run_id}/mirror/**")
            else:
                say(f"etswarm: observers: connect to {plan.observe_endpoint}, read etswarm/{plan.run_id}/mirror/**")
            try:
                status = supervise.run(plan)
            finally:
                if dep is not None:
                    _hosts_done(dep, plan)
            _realtime_verdict(plan, say)
            if later:
                _figures_later(plan.out, o.format, say)
            return status
        except PortTaken as exc:
            if o.port is not None:
                raise EtswarmError(f"{exc}; give another --port") from None
            out = plan.out
            skip.add(block.base)
            say(f"etswarm: {exc}; taking another block of ports")
        finally:
            block.release()
    raise EtswarmError(f"no block of free ports held after {LAUNCH_ATTEMPTS} attempts")


def _figures_later(out, formats, say) -> None:
    """A launched run's figures, drawn from its written folder by a detached process
    (:func:`etswarm.app.background.later`). Nothing for a run that never stepped."""
    try:
        steps = json.loads((Path(out) / "summary.json").read_text()).get("steps_done", 0)
    except (OSError, ValueError):
        return  # (no folder to draw from: the run's own lines said why)
    if steps < 2:
        return
    background.later(out, say=say, plots=True, formats=formats)


def _realtime_verdict(plan, say) -> None:
    """A realtime run's last line: whether it kept up with the wall clock, with the figures."""
    from etswarm.engine import realtime

    if plan.mode != "realtime":
        return
    try:
        summary = json.loads((Path(plan.out) / "summary.json").read_text())
    except (OSError, ValueError):
        return
    if summary.get("steps_done", 0) > 1 and "deadline_misses" in summary:
        held, line = realtime.verdict(summary)
        say(line if held else f"etswarm: {line}", err=not held)
