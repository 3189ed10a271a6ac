"""``etswarm simulate | analyze | report | launch | ...`` — the command line.

Every user error prints one line, ``etswarm: error: ...``, and exits with 2.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import shlex
import signal
import sys
from pathlib import Path

from etswarm.app import procargs
from etswarm.errors import EtswarmError

logger = logging.getLogger(__name__)

EXIT_FAILED = 1  # the run ran but did not give a result (it diverged)
AGENT_TIMEOUT_MARGIN_S = 10.0  # an agent waits this much longer for the plant than the plant for an agent
LAUNCH_ATTEMPTS = 8  # port blocks tried when other programs take ports
LAUNCH_TICKS_PER_S = 1000.0  # a launched run's pace, roughly, for announcing long ones
EXIT_USAGE = 2
EXIT_INTERRUPTED = 130
EXIT_BROKEN_PIPE = 141  # as a process killed by SIGPIPE


def _scenario_args(p: argparse.ArgumentParser, *, trigger: bool = True) -> None:
    p.add_argument("config", help="scenario TOML file")
    if trigger:
        p.add_argument("--trigger", choices=["always", "periodic", "estimation_error", "lyapunov"],
                       help="override trigger.kind")
    p.add_argument("--tasks", choices=["both", "centroid", "formation"], help="which tasks are active")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override any config key; VALUE is read as TOML (a bare word is a string); repeatable")
    p.add_argument("--memory-budget", default=None, metavar="SIZE",
                   help="refuse runs, sweeps and analyses needing more memory than this (e.g. 8GiB; default half "
                        "of the machine's memory, or $ETSWARM_MEMORY_BUDGET)")


def _load(args, **kw):
    from etswarm import scenario

    return scenario.load(args.config, overrides=args.overrides, trigger=getattr(args, "trigger", None),
                         tasks=args.tasks, **kw)


def cmd_simulate(args) -> int:
    from etswarm.engine import batch
    from etswarm.app import launch, procargs
    from etswarm.outputs import runfolder
    from etswarm import scenario
    from etswarm.app.progress import Progress

    if args.seeds is not None:
        return _simulate_seeds(args)
    scn = _load(args)
    real = sorted({f.kind for f in scn.model.faults if f.kind in scenario.HOST_FAULTS})
    if real:
        print(f"etswarm: {' and '.join(real)} faults happen to real links between hosts: the batch engine has none "
              "(etswarm launch --hosts K applies them)", file=sys.stderr)
    every = procargs.rerun_every(args, scn.dt)
    out = (runfolder.fresh_out(args.out) if args.out
           else runfolder.new_run_dir("runs", f"{scn.name}-{scn.trigger.kind}-{scn.tasks_name}"))
    viewer = _web_viewer(args)
    engine = batch.BatchEngine(scn, record_every=every)
    _announce(scn)
    bar = Progress(dt=scn.dt, enabled=not args.quiet)
    res = engine.run(progress=bar)
    bar.close()
    recording = []  # the recording is made from the written data by a process of its own, while plots are drawn

    def record(run_dir):
        signal.signal(signal.SIGINT, signal.default_int_handler)  # the data is out: Ctrl-C may stop the plots
        if not args.no_rerun:
            recording.append(launch.record_run(run_dir, save=args.save or str(out / "recording.rrd"),
                                               connect=viewer.grpc_url if viewer else args.rerun_connect,
                                               spawn=args.spawn, serve=args.serve, headless=args.headless,
                                               every=every))

    if not res.complete and "diverged" not in res.extra:
        print(f"etswarm: interrupted at step {res.steps_done} of {scn.steps + 1}; the run folder keeps the steps "
              "done", file=sys.stderr)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # a Ctrl-C now must not leave a folder without its summary
    summary = runfolder.write(res, out, plots=not args.no_plots and res.steps_done > 1, on_data=record,
                              formats=args.format)
    for proc in recording:
        proc.wait()
    print(runfolder.headline(out, summary))
    if viewer is not None:
        try:
            _keep_serving(viewer)
        finally:
            viewer.stop()
    if "diverged" in res.extra:
        print(f"etswarm: {res.extra['diverged']['message']}", file=sys.stderr)
        return EXIT_FAILED
    return 0 if res.complete else EXIT_INTERRUPTED


def _simulate_seeds(args) -> int:
    """``simulate --seeds K``: the scenario over K seeds, an ensemble folder."""
    from etswarm.engine import ensemble
    from etswarm import resources
    from etswarm.outputs import runfolder
    from etswarm.app.progress import Progress

    seeds = _seed_list(args)
    if args.jobs < 1:
        raise EtswarmError(f"--jobs must be >= 1, got {args.jobs}")
    if "seed" in {o.split("=", 1)[0].strip() for o in args.overrides}:
        raise EtswarmError("--seeds and --set seed=... both set the seed: give one (--seed-start moves the seeds)")
    scn = _load(args)
    if args.save or args.spawn or args.rerun_connect or args.serve or args.serve_web:
        print("etswarm: an ensemble is not recorded for the viewer (simulate one seed with --set seed=S for that)",
              file=sys.stderr)
    resources.check(f"an ensemble of {len(seeds)} seeds", resources.ensemble_bytes(scn, len(seeds), args.jobs),
                    hint="run fewer seeds, or fewer at a time (--jobs)")
    out = (runfolder.fresh_out(args.out) if args.out
           else runfolder.new_run_dir("runs", f"{scn.name}-{scn.trigger.kind}-{scn.tasks_name}-{len(seeds)}seeds"))
    bar = Progress(enabled=not args.quiet, unit="seeds", delay_s=0.5)
    ens = ensemble.run(args.config, seeds, overrides=args.overrides, trigger=args.trigger, tasks=args.tasks,
                       jobs=min(args.jobs, len(seeds)), progress=bar)
    bar.close()
    if not ens.complete and len(ens.seeds) < len(seeds):
        print(f"etswarm: interrupted after {len(ens.seeds)} of {len(seeds)} seeds; the folder keeps the seeds done",
              file=sys.stderr)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # a Ctrl-C now must not leave a folder without its summary
    summary = runfolder.write_ensemble(ens, out, plots=not args.no_plots, formats=args.format)
    print(runfolder.ensemble_headline(out, summary))
    if ensemble.same_everywhere(ens):
        print("etswarm: note: every seed gave the same figures: this scenario draws nothing random (no noise, no "
              "link losses or delays drawn, no random initial conditions)", file=sys.stderr)
    return 0 if ens.complete else EXIT_INTERRUPTED


def _announce(scn, ticks_per_s=None) -> None:
    from etswarm import resources

    line = resources.announcement(scn, ticks_per_s=ticks_per_s)
    if line:
        print(f"etswarm: {line}", file=sys.stderr)


def cmd_analyze(args) -> int:
    from etswarm.maths import analysis

    scn = _load(args, check_graph=False)
    rep = analysis.report(scn, on_line=None if args.json else lambda line: print(line, flush=True))
    if args.json:
        print(json.dumps(rep))
    return 0


def cmd_report(args) -> int:
    from etswarm.outputs import runfolder

    summary, ts = runfolder.load(args.run_dir)
    if ts["t"].size < 2:
        raise EtswarmError(f"{args.run_dir} holds {ts['t'].size} steps: nothing to draw (the run ended before it "
                           "stepped; see its summary.json)")
    if summary.get("ensemble"):
        path = runfolder.draw_ensemble(args.run_dir, formats=args.format)
        print(f"drew {path}")
        return 0
    helper = runfolder.PlotHelper.start(args.run_dir)  # (before matplotlib's import here: the two overlap)
    try:
        from etswarm.outputs import plots

        written = plots.draw_all(ts, summary, Path(args.run_dir) / "plots", helper=helper, formats=args.format)
    finally:
        if helper is not None:
            helper.close()
    print(f"drew {len(written)} plots in {Path(args.run_dir) / 'plots'}"
          + (f" ({', '.join(args.format)})" if len(args.format) > 1 else ""))
    return 0


def cmd_launch(args) -> int:
    import signal

    from etswarm.app import launch

    from etswarm.outputs import runfolder

    if args.out and not args.print_plan:
        runfolder.fresh_out(args.out)
    from etswarm import scenario

    scn = scenario.load(args.config, overrides=args.overrides, trigger=args.trigger, tasks=args.tasks)
    dep_model = scn.model.deployment
    hosts_spec = args.hosts if args.hosts is not None else dep_model.hosts
    real = [f for f in scn.model.faults if f.kind in scenario.HOST_FAULTS]
    if real and hosts_spec is None:
        raise EtswarmError(f"faults: {real[0].kind} happens to real links between hosts: give --hosts K (or "
                           "[deployment] hosts)")
    if hosts_spec is not None and not args.print_plan:
        from etswarm.app import hosts

        hosts.require_admin()
        hosts.plan_hosts(scn.n_robots, hosts_spec, dep_model.plant)  # (a wrong layout is said now)
    if args.agent_timeout is None:
        args.agent_timeout = dep_model.agent_timeout_s
    plant_args = ["--agent-timeout", str(args.agent_timeout), "--format", ",".join(args.format),
                  "--verdict-by-launcher"]
    if args.no_realtime_priority:
        plant_args.append("--no-realtime-priority")
    if args.quiet:
        plant_args.append("--quiet")
    if args.no_plots:
        plant_args.append("--no-plots")
    # an agent waits longer for the plant than the plant for an agent: the plant decides who is missing
    agent_args = ["--timeout", str(args.agent_timeout + AGENT_TIMEOUT_MARGIN_S)]
    if args.no_realtime_priority:
        agent_args.append("--no-realtime-priority")
    every = args.rerun_every
    if every is not None and every < 1:
        raise EtswarmError(f"--rerun-every must be >= 1, got {every}")
    url = args.rerun_connect
    if args.spawn and not args.print_plan:
        url = url or "default"
        if not launch.spawn_viewer():  # one viewer for every process of the run
            print("etswarm: the rerun viewer did not start; the run goes on without it", file=sys.stderr)
            url = None
    plan_kw = dict(trigger=args.trigger, tasks=args.tasks, overrides=args.overrides, run_id=args.run,
                   plant_args=plant_args, agent_args=agent_args, connect=args.connect,
                   rerun_url=None if url is None else (launch.VIEWER_URL if url == "default" else url),
                   rerun_serve=args.serve, rerun_save=args.save, rerun_every=every, rerun_off=args.no_rerun,
                   mode=args.mode)
    if args.insecure:
        print("etswarm: --insecure: plain TCP links, no identities, no access control: any process that reaches an "
              "endpoint reads and writes the run", file=sys.stderr)
    elif any(not str(c).startswith("tls/") for c in args.connect):
        raise EtswarmError(f"--connect {args.connect[0]}: a secure run links over tls/ only (or give --insecure)")
    if args.print_plan and hosts_spec is not None:  # the commands for real machines, one host at a time
        print(launch.deployment_guide(args.config, scn, hosts_spec, plan_kw, insecure=args.insecure))
        return 0
    if args.print_plan:  # (the shell script removes the credentials when the run ends)
        cred = None if args.insecure else _issue(scn)
        plan = launch.make_plan(args.config, out=args.out, port=args.port, credentials=cred, **plan_kw)
        if cred is not None:
            _observer_set(cred, cred / "observer", plan)
        print(launch.shell_plan(plan))
        return 0
    signal.signal(signal.SIGTERM, _raise_interrupt)
    _announce(scn, ticks_per_s=LAUNCH_TICKS_PER_S)
    viewer = _web_viewer(args)
    if viewer is not None:
        plan_kw["rerun_url"] = viewer.grpc_url
    from etswarm.wire import credentials

    credentials.cleanup()  # what killed launches left
    cred = None if args.insecure else _issue(scn)
    try:
        status = _launch_attempts(args, scn, plan_kw, cred, hosts_spec, real)
        if viewer is not None:
            _keep_serving(viewer)
        return status
    finally:
        if viewer is not None:
            viewer.stop()
        from etswarm.wire import credentials

        if cred is not None and not args.keep_credentials:
            credentials.remove(cred)
        elif cred is not None:
            credentials.keep(cred)
            print(f"etswarm: the run's credentials are kept in {cred}", file=sys.stderr)


def _web_viewer(args):
    """``--serve-web [ADDR]``: rerun's web viewer for this run, serving on ADDR (127.0.0.1 by default); its URL
    is said at once."""
    from etswarm.app import launch

    if args.serve_web is None:
        return None
    if args.no_rerun:
        raise EtswarmError("--serve-web and --no-rerun: the web viewer shows the recording; give one")
    viewer = launch.serve_web(args.serve_web)
    where = ("every interface: anyone who reaches this machine can watch the run" if args.serve_web in
             ("0.0.0.0", "::") else f"{args.serve_web} only")
    print(f"etswarm: watch the run in a browser: {viewer.url} (serving on {where})", file=sys.stderr, flush=True)
    return viewer


def _keep_serving(viewer) -> None:
    """After the run: the web viewer keeps the recording for browsers until Ctrl-C."""
    print(f"etswarm: the web viewer keeps serving the run at {viewer.url}; Ctrl-C stops it", file=sys.stderr,
          flush=True)
    signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        viewer.proc.wait()
    except KeyboardInterrupt:
        pass


def _issue(scn):
    """The run's identities, in a fresh private directory."""
    import time

    from etswarm.wire import acl, credentials

    t0 = time.perf_counter()
    cred = credentials.private_dir()
    credentials.issue(cred, acl.roles(scn.n_robots))
    logger.info("issued %d certificates in %.3f s", scn.n_robots + 2, time.perf_counter() - t0)
    return cred


def _observer_set(cred, where, plan) -> Path:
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


def _launch_attempts(args, scn, plan_kw, cred, hosts_spec=None, real=()) -> int:
    from etswarm.app import launch

    out, skip = args.out, set()
    for _attempt in range(LAUNCH_ATTEMPTS):
        block = launch.PortBlock.take(args.port or procargs.DEFAULT_PORT, launch.ports_needed(scn.n_robots),
                                      explicit=args.port is not None, skip=skip)
        dep = None
        try:
            plan = launch.make_plan(args.config, out=out, block=block, credentials=cred, **plan_kw)
            dep = _hosts(hosts_spec, real, scn, plan)
            print(f"etswarm: run {plan.run_id}: plant on {plan.scheme}/{plan.address('plant')}:{plan.port}, "
                  f"{plan.n_robots} agents" + (f" on {len(dep.hosts) - (dep.plant_host == 'p')} hosts (network "
                                               f"namespaces {dep.tag})" if dep else ""), file=sys.stderr)
            if cred is not None:
                where = Path(args.observer_credentials) if args.observer_credentials else Path(cred) / "observer"
                session = _observer_set(cred, where, plan)
                print(f"etswarm: observers: zenoh.Config.from_file({str(session)!r}), then subscribe to "
                      f"etswarm/{plan.run_id}/mirror/**", file=sys.stderr)
            else:
                print(f"etswarm: observers: connect to {plan.observe_endpoint}, read etswarm/{plan.run_id}/mirror/**",
                      file=sys.stderr)
            try:
                status = launch.run(plan)
            finally:
                if dep is not None:
                    _hosts_done(dep, plan)
            _realtime_verdict(plan)
            return status
        except launch.PortTaken as exc:
            if args.port is not None:
                raise EtswarmError(f"{exc}; give another --port") from None
            out = plan.out
            skip.add(block.base)
            print(f"etswarm: {exc}; taking another block of ports", file=sys.stderr)
        finally:
            block.release()
    raise EtswarmError(f"no block of free ports held after {LAUNCH_ATTEMPTS} attempts")


def _realtime_verdict(plan) -> None:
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
        print(line if held else f"etswarm: {line}", file=sys.stdout if held else sys.stderr)


def _raise_interrupt(*_):
    raise KeyboardInterrupt


def cmd_cleanup(args) -> int:
    """``etswarm cleanup``: remove the network namespaces, bridges and links that launches with ``--hosts``
    left behind (a launcher killed with SIGKILL cannot), and credential directories of runs no longer running."""
    from etswarm.wire import credentials
    from etswarm.app import hosts

    removed = []
    if hosts.can_admin_network():
        removed += hosts.cleanup()
    elif hosts.leftovers():
        raise EtswarmError("cleanup of network namespaces needs root or CAP_NET_ADMIN")
    removed += credentials.cleanup()
    print(f"etswarm: removed {len(removed)}: {', '.join(removed)}" if removed else "etswarm: nothing left behind")
    return 0


def cmd_credentials(args) -> int:
    from etswarm.wire import acl, credentials

    scn = _load(args)
    out = Path(args.out)
    if out.exists() and any(out.iterdir()):
        raise EtswarmError(f"--out {out}: not empty (credentials are issued into a fresh directory)")
    hosts = list(credentials.DEFAULT_HOSTS) + list(args.host)
    credentials.issue(out, acl.roles(scn.n_robots), hosts=hosts)
    print(f"credentials of a run of {scn.n_robots} robots in {out} (mode 0700): ca.pem and "
          f"{', '.join(f'{r}.pem/.key' for r in acl.roles(scn.n_robots))}; valid for {', '.join(hosts)}, "
          f"{credentials.VALID_DAYS} days")
    return 0


def cmd_sweep(args) -> int:
    import time

    from etswarm.outputs import runfolder, sweeps
    from etswarm.engine import sweep
    from etswarm.app.progress import Progress

    t0 = time.perf_counter()
    if not args.params:
        raise EtswarmError("give at least one --param KEY=SPEC")
    if args.jobs < 1:
        raise EtswarmError(f"--jobs must be >= 1, got {args.jobs}")
    formats = args.format
    params = [sweep.parse_param(p) for p in args.params]
    budget = sweep.parse_budget(args.budget)
    seeds = _seed_list(args) if args.seeds else None
    points = sweep.build_points(args.config, params, trigger=args.trigger, tasks=args.tasks, overrides=args.overrides,
                                seeds=seeds)
    keys_ = [k for k, _ in params]
    first = next(p for p in points if p.scn is not None).scn
    out = runfolder.fresh_out(args.out) if args.out else runfolder.new_run_dir("sweeps", f"{first.name}-sweep")
    out.mkdir(parents=True, exist_ok=True)
    helper = runfolder.PlotHelper.start(out)  # its matplotlib import overlaps the runs
    try:
        bar = Progress(enabled=not args.quiet, unit="points", delay_s=0.5)
        rows = sweep.run(points, jobs=args.jobs, backend=args.backend, progress=bar)
        bar.close()
        if seeds:
            sweeps.write_csv(out / "sweep_seeds.csv", rows, keys_)
            rows = sweep.aggregate(rows, keys_)
        front = sweep.front_mask(rows, args.objective)
        sweeps.write_csv(out / "sweep.csv", rows, keys_, front=front)
        detect = args.objective in sweep.DETECTION_FIGURES
        limits, words = (budget, ", ".join(f"{k} <= {v:g}" for k, v in budget.items()) or "none") if detect \
            else sweep.budget_of(rows, budget)
        best = sweep.best_point(rows, limits, objective=args.objective)
        if best is not None:
            point = next(p for p in points if p.scn is not None and all(
                repr(p.values[k]) == repr(rows[best][k]) for k in keys_))
            sweeps.write_best(out / "best.toml", point, words)
        sweeps.plot_pareto(out / "pareto.png", rows, keys_, error_key=args.objective, helper=helper, best=best,
                          formats=formats,
                          title=f"{first.name}: {len(rows)} points{f' x {len(seeds)} seeds' if seeds else ''}, "
                                f"trigger {first.trigger.kind}, tasks {first.tasks_name}")
    finally:
        if helper is not None:
            helper.close()
    valid = [r for r in rows if not r.get("error")]
    n_conv = sum(bool(r["converged"]) for r in valid)
    bad = len(rows) - len(valid)
    best_txt = (f"no {'' if detect else 'converged '}point within the budget ({words}): no best.toml" if best is None else
                "best: " + ", ".join(f"{k} = {rows[best][k]!r}" for k in keys_)
                + f" ({rows[best]['broadcasts']:.0f} broadcasts, ratio {rows[best]['broadcast_ratio']:.3f}; budget "
                  f"{words})")
    print(f"sweep folder: {out} | {len(rows)} points, {n_conv} converged"
          + (f", {bad} invalid (their reason is in sweep.csv)" if bad else "")
          + f" | {best_txt} | {time.perf_counter() - t0:.2f} s")
    edges = sweep.on_boundary(rows, best, params) if best is not None else []
    if edges:
        sys.stdout.flush()
        print(f"etswarm: warning: the best point lies on the boundary of the swept range ({'; '.join(edges)}): the "
              "best may lie beyond it, widen the range", file=sys.stderr)
    return 0


def _seed_list(args) -> list[int]:
    if args.seeds < 1:
        raise EtswarmError(f"--seeds must be >= 1, got {args.seeds}")
    if args.seed_start < 0:
        raise EtswarmError(f"--seed-start must be >= 0, got {args.seed_start}")
    return list(range(args.seed_start, args.seed_start + args.seeds))


def cmd_compare(args) -> int:
    from etswarm.outputs import compare, runfolder

    if len(args.run_dirs) < 2:
        raise EtswarmError("give two or more run folders to compare")
    loaded = [(Path(d), *runfolder.load(d)) for d in args.run_dirs]
    names = compare.labels([(d, s) for d, s, _ in loaded])
    rows = [compare.row(d, s, ts, label) for (d, s, ts), label in zip(loaded, names)]
    print(compare.table(rows))
    if args.csv:
        compare.write_csv(args.csv, rows)
    if args.json:
        compare.write_json(args.json, rows)
    if args.no_plots:
        return 0
    out = runfolder.fresh_out(args.out) if args.out else runfolder.new_run_dir("runs", "compare")
    written = compare.plot([(label, s, ts) for (_, s, ts), label in zip(loaded, names)], out, formats=args.format)
    print(f"overlay plots: {', '.join(str(p) for p in written)}")
    return 0


def _hosts_count(text: str) -> int:
    try:
        k = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number of hosts, got {text!r}") from None
    if not 1 <= k <= 99:
        raise argparse.ArgumentTypeError(f"between 1 and 99 hosts, got {k}")
    return k


def _web_flag(p) -> None:
    p.add_argument("--serve-web", nargs="?", const="127.0.0.1", default=None, metavar="ADDR",
                   help="serve the run live to rerun's web viewer and print the URL to open; on 127.0.0.1 unless ADDR "
                        "says otherwise (0.0.0.0: every interface); after the run it serves until Ctrl-C")


def build_parser() -> argparse.ArgumentParser:
    p = procargs.Parser(prog="etswarm", description="Event-triggered controller-observer swarms: batch engine and Zenoh runtime.")
    p.add_argument("-v", "--verbose", action="count", default=0, help="more log output")

    sub = p.add_subparsers(dest="command", required=True, parser_class=procargs.Parser)

    s = sub.add_parser("simulate", help="run a scenario in the batch engine and write a run folder")
    _scenario_args(s)
    s.add_argument("--out", help="run folder (default: a fresh one under runs/)")
    s.add_argument("--quiet", action="store_true", help="no progress bar")
    s.add_argument("--no-plots", action="store_true", help="skip drawing plots (etswarm report draws them later)")
    procargs.add_format(s)
    s.add_argument("--seeds", type=int, default=None, metavar="K",
                   help="run the scenario over K seeds (every draw of a run comes from its seed): an ensemble folder "
                        "with each seed's figures, their mean, std and 95 %% interval")
    s.add_argument("--seed-start", type=int, default=0, help="the first seed of --seeds (default 0)")
    s.add_argument("--jobs", type=int, default=os.cpu_count() or 1,
                   help="worker processes for --seeds (default: all cores)")
    procargs.add_viewer(s)
    _web_flag(s)
    s.set_defaults(func=cmd_simulate)

    a = sub.add_parser("analyze", help="design-time analysis: connectivity, spectra, lambda_M, mu")
    _scenario_args(a)
    a.add_argument("--json", action="store_true", help="print one JSON object")
    a.set_defaults(func=cmd_analyze)

    la = sub.add_parser("launch", help="run a scenario as real processes over Zenoh (plant + one agent per robot)")
    _scenario_args(la)
    la.add_argument("--out", help="run folder (default: a fresh one under runs/)")
    la.add_argument("--run", help="run id (default: fresh); namespaces every Zenoh key")
    la.add_argument("--port", type=procargs.port_number,
                    help="plant port on 127.0.0.1; agents take the next ones (default 7447, or the next free block)")
    la.add_argument("--mode", choices=["lockstep", "realtime"], default="lockstep",
                    help="lockstep: exact, equals simulate; realtime: the plant runs on the wall clock at dt")
    la.add_argument("--no-realtime-priority", action="store_true",
                    help="realtime mode: leave the scheduling as it is (by default the plant's clock and every "
                         "process's transport threads run at a realtime priority where the OS permits)")
    la.add_argument("--agent-timeout", type=procargs.positive_seconds, default=None,
                    help="seconds of silence before an agent is declared lost (default: [deployment] "
                         "agent_timeout_s, 10)")
    la.add_argument("--hosts", type=_hosts_count, default=None, metavar="K",
                    help="run the processes on K hosts: network namespaces joined by a bridge (needs root or "
                         "CAP_NET_ADMIN; [deployment] in the scenario says more)")
    la.add_argument("--quiet", action="store_true", help="no progress bar")
    la.add_argument("--no-plots", action="store_true")
    procargs.add_format(la)
    la.add_argument("--print-plan", action="store_true", help=argparse.SUPPRESS)
    la.add_argument("--plan", dest="print_plan", action="store_true",
                    help="print the commands instead of running them (with --hosts: per host, for real machines)")
    la.add_argument("--insecure", action="store_true",
                    help="plain TCP, no identities, no access control (by default every link is TLS with per-run "
                         "certificates and each process's access control is derived from the graph)")
    la.add_argument("--keep-credentials", action="store_true",
                    help="keep the run's certificates and keys after it ends (they are removed otherwise)")
    la.add_argument("--observer-credentials", default=None, metavar="DIR",
                    help="write the observer's credentials and session file here (default: with the run's, removed "
                         "at the end)")
    procargs.add_viewer(la, zenoh=True)
    _web_flag(la)
    la.set_defaults(func=cmd_launch)

    sw = sub.add_parser("sweep", help="sweep parameters in the batch engine: messages against error")
    _scenario_args(sw)
    sw.add_argument("--param", dest="params", action="append", default=[], metavar="KEY=SPEC",
                    help="a swept key: list 0.1,0.3,0.5, range start:stop:count or log:start:stop:count; "
                         "several --param form a grid")
    sw.add_argument("--jobs", type=int, default=os.cpu_count() or 1, help="worker processes (default: all cores)")
    sw.add_argument("--backend", choices=["local", "ray"], default="local",
                    help="local processes, or a Ray cluster (pip install -e '.[ray]'; RAY_ADDRESS picks the cluster)")
    sw.add_argument("--objective", default="integral_estimation_error",
                    choices=["integral_estimation_error", "max_estimation_error", "final_estimation_error",
                             "detection_delay_s", "false_alarms"],
                    help="the figure plotted against the broadcast ratio in pareto.png (the detection figures need "
                         "[detection] and an actuator fault)")
    sw.add_argument("--budget", action="append", default=[], metavar="FIGURE=MAX",
                    help="best.toml is the fewest-broadcasts converged point with FIGURE <= MAX (repeatable; default: "
                         f"integral_estimation_error within {1.5:g} x the smallest among the converged)")
    sw.add_argument("--seeds", type=int, default=None, metavar="K",
                    help="run every point over K seeds: sweep.csv holds means and 95 %% intervals, sweep_seeds.csv "
                         "every run")
    sw.add_argument("--seed-start", type=int, default=0, help="the first seed of --seeds (default 0)")
    procargs.add_format(sw)
    sw.add_argument("--out", help="sweep folder (default: a fresh one under sweeps/)")
    sw.add_argument("--quiet", action="store_true", help="no progress bar")
    sw.set_defaults(func=cmd_sweep)

    cr = sub.add_parser("credentials", help="issue a run's identities ahead of time (a deployment across machines)")
    _scenario_args(cr, trigger=False)
    cr.add_argument("--out", required=True, help="a fresh directory for them (made private: mode 0700)")
    cr.add_argument("--host", action="append", default=[], metavar="ADDR",
                    help="an address or name the processes listen on (the certificates name it); repeatable")
    cr.set_defaults(func=cmd_credentials)

    cu = sub.add_parser("cleanup", help="remove what killed launches left: network namespaces and links of "
                                        "--hosts runs, credential directories")
    cu.set_defaults(func=cmd_cleanup)

    c = sub.add_parser("compare", help="a table of runs' summaries and overlay plots of their errors")
    c.add_argument("run_dirs", nargs="+", metavar="RUN_DIR")
    c.add_argument("--out", help="folder for the overlay plots (default: a fresh one under runs/)")
    c.add_argument("--csv", metavar="FILE", help="write the table as CSV (a figure's 95 %% interval in two columns)")
    c.add_argument("--json", metavar="FILE", help="write the table as JSON")
    c.add_argument("--no-plots", action="store_true", help="the table only")
    procargs.add_format(c)
    c.set_defaults(func=cmd_compare)

    r = sub.add_parser("report", help="(re)draw the plots of a run folder")
    r.add_argument("run_dir")
    procargs.add_format(r)
    r.set_defaults(func=cmd_report)
    return p


def main(argv=None) -> int:
    try:
        signal.signal(signal.SIGINT, signal.default_int_handler)  # from here on Ctrl-C is a KeyboardInterrupt
        parser = build_parser()
        args = parser.parse_args(argv)
        logging.basicConfig(level=logging.WARNING - 10 * args.verbose, format="%(levelname)s %(name)s: %(message)s")
        from etswarm.outputs import provenance

        # the command as typed, recorded in summary.json by this process and the processes it starts
        before = os.environ.get(provenance.ENV_COMMAND)
        os.environ[provenance.ENV_COMMAND] = shlex.join(
            ["etswarm", *(sys.argv[1:] if argv is None else [str(a) for a in argv])])
        if getattr(args, "memory_budget", None) is not None:
            from etswarm import resources

            try:
                resources.parse_bytes(args.memory_budget)
            except ValueError as exc:
                raise EtswarmError(f"--memory-budget: {exc}") from None
            os.environ[resources.ENV] = args.memory_budget  # (the processes a command starts inherit it)
        try:
            return args.func(args)
        finally:
            if before is None:
                os.environ.pop(provenance.ENV_COMMAND, None)
            else:
                os.environ[provenance.ENV_COMMAND] = before
    except EtswarmError as exc:
        print(f"etswarm: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("etswarm: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except BrokenPipeError:  # the reader of our output went away (| head): leave quietly
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return EXIT_BROKEN_PIPE


FAST_EXIT = {"sweep", "simulate", "report", "compare", "launch"}  # commands whose work is all written when main returns


def entry() -> None:
    """The console script: :func:`main`, then, for :data:`FAST_EXIT` commands, exit without the interpreter's
    teardown (unloading numba's compiled code and matplotlib is slow; every file is closed by then)."""
    from etswarm.runtime import stopping

    fast = len(sys.argv) > 1 and sys.argv[1] in FAST_EXIT
    if fast:
        stopping.arm_fast_exit()
    code = main()
    if fast:
        stopping.exit_now(code)
    sys.exit(code)


if __name__ == "__main__":
    entry()
