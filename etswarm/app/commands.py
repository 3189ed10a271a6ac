"""What each ``etswarm`` command does with its parsed command line: it calls the Python API
(:mod:`etswarm.app.api`) and prints; every user error is an :class:`~etswarm.errors.EtswarmError`."""

from __future__ import annotations

import json
import signal
import sys
import time
from pathlib import Path

from etswarm.app import api, background, procargs
from etswarm.errors import EtswarmError

EXIT_FAILED = 1  # the run ran but did not give a result (it diverged)
EXIT_INTERRUPTED = 130


def _say(text: str, *, err: bool = True) -> None:
    print(text, file=sys.stderr if err else sys.stdout, flush=True)


def _load(args, **kw):
    from etswarm import scenario

    return scenario.load(args.config, overrides=args.overrides, trigger=getattr(args, "trigger", None),
                         tasks=args.tasks, **kw)


def simulate(args) -> int:
    """``etswarm simulate``: the batch engine, a run folder; or an ensemble with ``--seeds``."""
    from etswarm import scenario
    from etswarm.app.launch import orchestrate, viewers
    from etswarm.app.progress import Progress
    from etswarm.outputs import runfolder

    if args.seeds is not None:
        return _ensemble(args)
    scn = _load(args)
    real = sorted({f.kind for f in scn.model.faults if f.kind in scenario.HOST_FAULTS})
    if real:
        _say(f"etswarm: {' and '.join(real)} faults happen to real links between hosts: the batch engine has none "
             "(etswarm launch --hosts K applies them)")
    every = procargs.rerun_every(args, scn.dt)
    procargs.view_agents(args.view_agent, scn.n_robots)  # (a bad --view-agent is one line before the run)
    out = (runfolder.fresh_out(args.out) if args.out
           else runfolder.new_run_dir("runs", f"{scn.name}-{scn.trigger.kind}-{scn.tasks_name}"))
    viewer = viewers.web_viewer(args.serve_web, no_rerun=args.no_rerun, say=_say)
    orchestrate.announce(scn, say=_say)
    _channel_warnings(scn)
    live = viewer is not None or args.rerun_connect or args.spawn or args.serve
    later = not (background.wanted_wait(args.wait) or live or (args.no_plots and args.no_rerun))
    recording = None
    if not args.no_rerun and not later:  # started now: its imports overlap the run; it draws once the data is written
        recording = viewers.record_run(out, save=args.save or str(out / "recording.rrd"),
                                       connect=viewer.grpc_url if viewer else args.rerun_connect, spawn=args.spawn,
                                       serve=args.serve, headless=args.headless, every=every, wait=True,
                                       view_agent=args.view_agent)
    bar = Progress(dt=scn.dt, enabled=not args.quiet)

    def compiling():
        bar.bar.clear()
        _say("etswarm: compiling the engine for this kind of run, once (the first run after an install or an "
             "update: later runs load it at once) ...")

    try:
        run = api.simulate(scn, progress=bar, record_every=scn.model.record_every or every,
                           on_slow_start=None if args.quiet else compiling)
    finally:
        bar.close()
    res = run._result
    if not res.complete and "diverged" not in res.extra:
        _say(f"etswarm: interrupted at step {res.steps_done} of {scn.steps + 1}; the run folder keeps the steps done")

    def data_written(folder):
        signal.signal(signal.SIGINT, signal.default_int_handler)  # the data is out: Ctrl-C may stop the plots
        if recording is not None:
            recording.go()

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # a Ctrl-C now must not leave a folder without its summary
    try:
        run.save(out, plots=not (args.no_plots or later), formats=args.format, on_data=data_written)
    finally:
        if recording is not None:
            recording.finish()
    print(runfolder.headline(out, run.summary), flush=True)
    if later:
        _outputs_later(out, args, every)
    if viewer is not None:
        try:
            viewers.keep_serving(viewer, say=_say)
        finally:
            viewer.stop()
    if "diverged" in res.extra:
        _say(f"etswarm: {res.extra['diverged']['message']}")
        return EXIT_FAILED
    return 0 if res.complete else EXIT_INTERRUPTED


def _channel_warnings(scn) -> None:
    """A shared channel's range that leaves graph links out of reach: a warning per link, before the run."""
    from etswarm.maths import graph as graphs
    from etswarm.network import medium

    c = scn.model.channel
    if c.kind != "shared":
        return
    for j, i, d0, df in medium.unreachable(graphs.links(scn.adjacency), scn.x0, scn.offsets, c.range_m):
        where = (f"{d0:.3g} m apart at the start" if d0 > c.range_m else "") + \
            (" and " if d0 > c.range_m and df > c.range_m else "") + \
            (f"{df:.3g} m apart in formation (it never reaches once the team holds it)" if df > c.range_m else "")
        _say(f"etswarm: warning: link {j + 1} -> {i + 1}: robots {j + 1} and {i + 1} are {where}, beyond "
             f"channel.range_m = {c.range_m:g} m")


def _outputs_later(out: Path, args, every: int) -> None:
    """The figures and the recording of a batch run whose data is written, by a detached process
    (:func:`etswarm.app.background.later`)."""
    record = None if args.no_rerun else (args.save or str(out / "recording.rrd"))
    background.later(out, say=_say, plots=not args.no_plots, formats=args.format, record=record, every=every,
                     view_agent=args.view_agent)


def _seeds(args) -> list[int]:
    if args.seeds < 1:
        raise EtswarmError(f"--seeds must be >= 1, got {args.seeds}")
    if args.seed_start < 0:
        raise EtswarmError(f"--seed-start must be >= 0, got {args.seed_start}")
    return list(range(args.seed_start, args.seed_start + args.seeds))


def _ensemble(args) -> int:
    """``simulate --seeds K``: the scenario over K seeds, an ensemble folder."""
    from etswarm import resources
    from etswarm.app.progress import Progress
    from etswarm.outputs import runfolder

    seeds = _seeds(args)
    if args.jobs < 1:
        raise EtswarmError(f"--jobs must be >= 1, got {args.jobs}")
    if "seed" in {o.split("=", 1)[0].strip() for o in args.overrides}:
        raise EtswarmError("--seeds and --set seed=... both set the seed: give one (--seed-start moves the seeds)")
    scn = _load(args)
    if args.save or args.spawn or args.rerun_connect or args.serve or args.serve_web:
        _say("etswarm: an ensemble is not recorded for the viewer (simulate one seed with --set seed=S for that)")
    resources.check(f"an ensemble of {len(seeds)} seeds", resources.ensemble_bytes(scn, len(seeds), args.jobs),
                    hint="run fewer seeds, or fewer at a time (--jobs)")
    out = (runfolder.fresh_out(args.out) if args.out
           else runfolder.new_run_dir("runs", f"{scn.name}-{scn.trigger.kind}-{scn.tasks_name}-{len(seeds)}seeds"))
    bar = Progress(enabled=not args.quiet, unit="seeds", delay_s=0.5)
    signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        table = api.ensemble(scn, seeds, jobs=min(args.jobs, len(seeds)), progress=bar, out=out,
                             plots=not args.no_plots, formats=args.format)
    finally:
        bar.close()
    summary = table.summary
    if not summary["complete"] and len(summary["seeds"]) < len(seeds):
        _say(f"etswarm: interrupted after {len(summary['seeds'])} of {len(seeds)} seeds; the folder keeps the seeds "
             "done")
    print(runfolder.ensemble_headline(out, summary))
    if summary["same_everywhere"]:
        _say("etswarm: note: every seed gave the same figures: this scenario draws nothing random (no noise, no "
             "link losses or delays drawn, no random initial conditions)")
    return 0 if summary["complete"] else EXIT_INTERRUPTED


def analyze(args) -> int:
    """``etswarm analyze``: the design-time analysis, line by line or as one JSON object."""
    scn = _load(args, check_graph=False)
    rep = api.analyze(scn, on_line=None if args.json else lambda line: print(line, flush=True))
    if args.json:
        print(json.dumps(rep))
    return 0


def report(args) -> int:
    """``etswarm report RUN_DIR``: (re)draw a run's or an ensemble's figures from its data."""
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


def launch(args) -> int:
    """``etswarm launch``: the run as real processes (:func:`etswarm.app.launch.orchestrate.launch`)."""
    from etswarm.app.launch import LaunchOptions, orchestrate

    return orchestrate.launch(LaunchOptions.of(args), say=_say)


def sweep(args) -> int:
    """``etswarm sweep``: a grid of parameters in the batch engine, its folder and its best point."""
    from etswarm.app.progress import Progress
    from etswarm.engine import sweep as sweeps

    t0 = time.perf_counter()
    if not args.params:
        raise EtswarmError("give at least one --param KEY=SPEC")
    if args.jobs < 1:
        raise EtswarmError(f"--jobs must be >= 1, got {args.jobs}")
    params = [sweeps.parse_param(p) for p in args.params]
    budget = sweeps.parse_budget(args.budget)
    seeds = _seeds(args) if args.seeds else None
    bar = Progress(enabled=not args.quiet, unit="points", delay_s=0.5)
    table = api.sweep(args.config, dict(params), overrides=args.overrides, trigger=args.trigger, tasks=args.tasks,
                      seeds=seeds, jobs=args.jobs, backend=args.backend, objective=args.objective, budget=budget,
                      progress=bar, out=args.out or True, formats=args.format,
                      wait=background.wanted_wait(args.wait))
    rows, s = table.rows, table.summary
    keys_ = [k for k, _ in params]
    best, words = s["best"], s["budget_words"]
    detect = args.objective in sweeps.DETECTION_FIGURES
    valid = [r for r in rows if not r.get("error")]
    n_conv = sum(bool(r["converged"]) for r in valid)
    bad = len(rows) - len(valid)
    best_txt = (f"no {'' if detect else 'converged '}point within the budget ({words}): no best.toml" if best is None
                else "best: " + ", ".join(f"{k} = {rows[best][k]!r}" for k in keys_)
                + f" ({rows[best]['broadcasts']:.0f} broadcasts, ratio {rows[best]['broadcast_ratio']:.3f}; budget "
                  f"{words})")
    print(f"sweep folder: {s['folder']} | {len(rows)} points, {n_conv} converged"
          + (f", {bad} invalid (their reason is in sweep.csv)" if bad else "")
          + f" | {best_txt} | {time.perf_counter() - t0:.2f} s")
    if s["pareto_pending"]:
        _say(f"etswarm: pareto.png is being drawn in the background (a second or two; the folder holds "
             f"{background.PENDING} until it is; --wait waits for it)")
    edges = sweeps.on_boundary(rows, best, params) if best is not None else []
    if edges:
        sys.stdout.flush()
        _say(f"etswarm: warning: the best point lies on the boundary of the swept range ({'; '.join(edges)}): the "
             "best may lie beyond it, widen the range")
    return 0


def compare(args) -> int:
    """``etswarm compare``: a table of runs' figures and overlay plots of their errors."""
    from etswarm.outputs import compare as comparing, runfolder

    if len(args.run_dirs) < 2:
        raise EtswarmError("give two or more run folders to compare")
    loaded = [(Path(d), *runfolder.load(d)) for d in args.run_dirs]
    names = comparing.labels([(d, s) for d, s, _ in loaded])
    rows = [comparing.row(d, s, ts, label) for (d, s, ts), label in zip(loaded, names)]
    print(comparing.table(rows))
    if args.csv:
        comparing.write_csv(args.csv, rows)
    if args.json:
        comparing.write_json(args.json, rows)
    if args.no_plots:
        return 0
    out = runfolder.fresh_out(args.out) if args.out else runfolder.new_run_dir("runs", "compare")
    written = comparing.plot([(label, s, ts) for (_, s, ts), label in zip(loaded, names)], out, formats=args.format)
    print(f"overlay plots: {', '.join(str(p) for p in written)}")
    return 0


def credentials(args) -> int:
    """``etswarm credentials``: a run's identities ahead of time, for processes on several machines."""
    from etswarm.wire import acl, credentials as creds

    scn = _load(args)
    out = Path(args.out)
    if out.exists() and any(out.iterdir()):
        raise EtswarmError(f"--out {out}: not empty (credentials are issued into a fresh directory)")
    hosts = list(creds.DEFAULT_HOSTS) + list(args.host)
    creds.issue(out, acl.roles(scn.n_robots), hosts=hosts)
    roles = acl.roles(scn.n_robots)
    shown = ", ".join(f"{r}/" for r in (roles if len(roles) <= 6 else [*roles[:3], "...", *roles[-2:]]))
    print(f"credentials of a run of {scn.n_robots} robots in {out}, one folder per process (mode 0700: "
          f"the authority's certificate and its own key pair): {shown}; give each process its own "
          f"(--credentials {out / 'agent-1'}); valid for {', '.join(hosts)}, {creds.VALID_DAYS} days")
    return 0


def cleanup(args) -> int:
    """``etswarm cleanup``: remove the network namespaces, bridges and links that launches with ``--hosts``
    left behind (a launcher killed with SIGKILL cannot), and credential directories of runs no longer running."""
    from etswarm.app import hosts
    from etswarm.wire import credentials as creds

    removed = []
    if hosts.can_admin_network():
        removed += hosts.cleanup()
    elif hosts.leftovers():
        raise EtswarmError("cleanup of network namespaces needs root or CAP_NET_ADMIN")
    removed += creds.cleanup()
    print(f"etswarm: removed {len(removed)}: {', '.join(removed)}" if removed else "etswarm: nothing left behind")
    return 0


def examples(args) -> int:
    """``etswarm examples [NAME ...] [--to DIR]``: the bundled scenarios, listed, or copied out to edit."""
    from etswarm.scenario import bundled

    if not args.names and not args.to:
        width = max(len(n) for n in bundled.names())
        for n in bundled.names():
            print(f"{n:<{width}}  {bundled.describe(n)}")
        print("(run one: etswarm simulate NAME; copy them out to edit: etswarm examples NAME ... --to DIR)",
              file=sys.stderr)
        return 0
    written = bundled.copy_out(args.names or bundled.names(), args.to or ".")
    print(f"copied {len(written)} files to {Path(args.to or '.')}: {', '.join(p.name for p in written)}")
    return 0


CHANNEL_WORK = 2e9  # the most station-slots one etswarm channel point may simulate


def channel(args) -> int:
    """``etswarm channel``: the scenario's ``[channel]`` on its own, against its closed form."""
    from etswarm.network import channel as medium_
    from etswarm.outputs import runfolder

    scn = _load(args, check_graph=False)
    c = scn.model.channel
    if args.saturated == bool(args.load):
        raise EtswarmError("give --saturated or --load p1,p2,...")
    if args.stations is None:
        args.stations = scn.n_robots
    if not 1 <= args.stations <= 100_000:
        raise EtswarmError(f"--stations {args.stations}: between 1 and 100000")
    if not 1_000 <= args.frames <= 10_000_000:
        raise EtswarmError(f"--frames {args.frames}: between 1000 and 10000000")
    if args.frames * args.stations > CHANNEL_WORK:  # (a station-slot costs a few ns: this is about a minute)
        raise EtswarmError(f"--frames {args.frames} x --stations {args.stations} = {args.frames * args.stations:.3g} "
                           f"station-slots: at most {CHANNEL_WORK:.0e}; give fewer frames")
    loads = [None] if args.saturated else _loads(args.load)
    frame = api.frame_bytes(scn)  # the estimate on the wire, and the channel's overhead
    med = medium_.Medium.of(c, frame)
    problem = med.problem()
    if problem:
        raise EtswarmError(problem)
    out = runfolder.fresh_out(args.out) if args.out else runfolder.new_run_dir("runs", f"channel-{c.mac}-{args.stations}")
    rows = []
    # saturated: the throughput against the number of stations, up to N; loaded: N stations at each load
    points = [(n, None) for n in _station_counts(args.stations)] if args.saturated else \
        [(args.stations, load) for load in loads]
    for n, load in points:
        m = medium_.simulate(med, n, load, frames=args.frames, seed=scn.seed)
        th = medium_.theory(med, n, load)
        rows.append({"load": "saturated" if load is None else load, "stations": n, "throughput": m.throughput,
                     "collision_probability": m.collision_probability,
                     "mean_delay_s": float(m.delays_s.mean()) if len(m.delays_s) else float("nan"),
                     "p99_delay_s": medium_.p99(m.delays_s), "frame_airtime_s": med.airtime_s,
                     "theory_throughput": None if th is None else th[0],
                     "theory_collision_probability": None if th is None else th[1],
                     "sent": m.sent, "received": m.received, "superseded": m.superseded})
        _say(f"{n} stations, load {rows[-1]['load']}: throughput {m.throughput:.4f}"
             + (f" (theory {th[0]:.4f})" if th is not None else " (no closed form)")
             + f", collisions {m.collision_probability:.4f}, mean delay {rows[-1]['mean_delay_s']:.3g} s")
    from etswarm.outputs import channels

    channels.write(out, rows, {"mac": c.mac, "stations": args.stations, "bitrate_bps": c.bitrate_bps,
                               "frame_bytes": frame, "frame_airtime_s": med.airtime_s, "p": c.p, "cw": c.cw,
                               "slot_s": c.slot_s, "difs_s": c.difs_s, "tdma_slot_s": med.tdma_slot,
                               "frames": args.frames, "seed": scn.seed, "config": str(args.config)},
                   formats=args.format)
    print(f"channel folder: {out} | {c.mac}, {args.stations} stations, {frame} bytes a frame "
          f"({med.airtime_s * 1e3:.3g} ms at {c.bitrate_bps:g} bit/s)")
    return 0


def _station_counts(n: int) -> list[int]:
    """Up to eight station counts from 2 to ``n`` (and ``n``): a saturated medium's curve."""
    import numpy as np

    if n < 3:
        return [n]
    return sorted({int(round(v)) for v in np.linspace(2, n, min(n - 1, 8))} | {n})


def _loads(text: str) -> list[float]:
    try:
        loads = [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise EtswarmError(f"--load {text!r}: probabilities, comma-separated (0.01,0.05,0.1)") from None
    if not loads or not all(0.0 < p <= 1.0 for p in loads):
        raise EtswarmError(f"--load {text!r}: each a probability in (0, 1]")
    return loads
