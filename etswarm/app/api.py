"""The Python API (``etswarm.load``, ``etswarm.simulate`` ...): the same functions the command line calls.

Every function that takes a ``scenario`` takes what :func:`load` takes: a
:class:`~etswarm.scenario.Scenario`, a TOML file, a bundled scenario's name
(``"thesis"``) or a dict of TOML data.
"""

from __future__ import annotations

from pathlib import Path

from etswarm import scenario as scenarios
from etswarm.errors import EtswarmError
from etswarm.outputs.results import Run, Table, open_run

__all__ = ["load", "simulate", "open_run", "analyze", "sweep", "ensemble", "launch", "examples", "Run", "Table"]


def load(source=None, /, *, trigger: str | None = None, tasks: str | None = None, overrides=(), **values):
    """A validated scenario.

    Parameters
    ----------
    source : a TOML file, a bundled scenario's name (``"thesis"``: :func:`examples` lists them), a dict of TOML
        data, or a :class:`~etswarm.scenario.Scenario` (changed by the keywords). None: the thesis scenario.
    trigger : ``trigger.kind`` (``"always"``, ``"periodic"``, ``"estimation_error"``, ``"lyapunov"``).
    tasks : ``"both"``, ``"centroid"`` or ``"formation"``.
    overrides : ``"KEY=VALUE"`` strings, as the command line's ``--set`` (VALUE read as TOML).
    **values : any key of the scenario as a keyword, in its units (``duration=3.0`` [s], ``dt=0.002`` [s]);
        a table as a dict, merged (``gains={"observer": 5.0}``); a dotted key with ``__`` for the dots
        (``trigger__sigma=0.2``) or ``**{"trigger.sigma": 0.2}``.

    Returns
    -------
    Scenario : frozen; ``x0`` (N, n) [m], ``xhat0`` (N, N, n) [m], ``adjacency`` (N, N), ``dt`` [s], ``steps`` K
        (samples 0..K), the trigger, the link model.

    Raises
    ------
    ScenarioError : one line naming the key that is wrong.
    """
    flat = {k.replace("__", "."): v for k, v in values.items()}
    if isinstance(source, scenarios.Scenario) and not (trigger or tasks or overrides or flat):
        return source
    if source is None:
        source = "thesis"
    raw, name = scenarios.raw_of(source)
    return scenarios.load(data=raw, source=name, overrides=list(overrides), values=flat, trigger=trigger,
                          tasks=tasks, base_dir=scenarios.folder_of(source))


def _scenario(scenario):
    return scenario if isinstance(scenario, scenarios.Scenario) else load(scenario)


def _bar(progress, *, dt=None, unit="steps"):
    """A progress callback: ``progress`` itself if callable, a bar on stderr if True, else None."""
    if callable(progress):
        return progress, None
    if progress:
        from etswarm.app.progress import Progress

        bar = Progress(dt=dt, unit=unit)
        return bar, bar
    return None, None


def simulate(scenario="thesis", *, progress=False, record_every: int | None = None, on_slow_start=None,
             **values) -> Run:
    """Run a scenario in the batch engine (docs/how-it-is-computed.md: the whole team in one process).

    Parameters
    ----------
    scenario : what :func:`load` takes; ``**values`` change it as :func:`load`'s keywords do
        (``simulate("thesis", duration=3.0)``).
    progress : True for a progress bar on stderr, or a callable ``progress(steps_done, steps_total)``.
    record_every : keep every agent's estimate every this many steps (default: about 100 Hz of simulated time).
    on_slow_start : called (from another thread) if loading the engine's compiled kernel takes long: it is
        being compiled (the first run of its kind after an install).

    Returns
    -------
    Run : the arrays (``run.t`` (K+1,) [s], ``run.x`` (K+1, N, n) [m], ``run.estimation_error`` (K+1, N) [m],
        ``run.fired`` (K+1, N) ...; :data:`etswarm.outputs.results.ARRAYS`), ``run.summary`` (the figures of
        ``summary.json``), ``run.save(folder)`` and ``run.figure(name)``. A Ctrl-C ends the run early: the
        steps done come back, ``run.complete`` False.
    """
    from etswarm.app import prewarm
    from etswarm.engine import batch, summary

    scn = load(scenario, **values) if values else _scenario(scenario)
    prewarm.start(scn)  # a first run after an install: the observer step compiles on the other core meanwhile
    engine = batch.BatchEngine(scn, record_every=record_every, threads=batch.threads_pay(scn),
                               frame_bytes=frame_bytes(scn) if scn.model.channel.kind == "shared" else None)
    call, bar = _bar(progress, dt=scn.dt)
    try:
        res = engine.run(progress=call, on_slow_start=on_slow_start)
    finally:
        if bar is not None:
            bar.close()
    return Run(summary.summarize(res), summary.timeseries(res), scenario=scn, result=res)


def frame_bytes(scn) -> int:
    """A broadcast's frame on the scenario's shared medium [bytes]: the estimate message as the wire writes it
    (:func:`etswarm.wire.layout.estimate_layout`) plus ``channel.overhead_bytes``."""
    from etswarm.wire import layout

    return layout.frame_bytes(scn.n_robots, scn.dims, scn.model.channel.overhead_bytes)


def analyze(scenario="thesis", *, on_line=None, **values) -> dict:
    """The design-time analysis (``etswarm analyze``): strong connectivity, the spectrum of ``−K_c*``, whether
    ``L̃c`` (2.51) is Hurwitz, ``λ_M``, and the Lyapunov trigger's ``λ_PM``, ``d`` and theoretical ``μ`` (2.85),
    as a dict. ``on_line(text)`` is called with each line as it is known; ``**values`` as :func:`simulate`'s."""
    from etswarm.maths import analysis

    scn = load(scenario, **values) if values or not isinstance(scenario, scenarios.Scenario) else scenario
    return analysis.report(scn, on_line=on_line)


def _params(params) -> list[tuple[str, list]]:
    """``{key: values or "start:stop:count"}`` (or ``["KEY=SPEC", ...]``) -> the sweep's ``[(key, values)]``."""
    from etswarm.engine import sweep as sweeps

    if isinstance(params, dict):
        out = []
        for key, spec in params.items():
            key = key.replace("__", ".")
            out.append(sweeps.parse_param(f"{key}={spec}") if isinstance(spec, str) else (key, list(spec)))
        return out
    return [sweeps.parse_param(p) for p in params]


def sweep(scenario, params, *, overrides=(), trigger: str | None = None, tasks: str | None = None, seeds=None,
          jobs: int = 1, backend: str = "local", objective: str = "integral_estimation_error",
          budget: dict | None = None, progress=False, out=None, formats=("png",), wait: bool = True) -> Table:
    """Sweep parameters in the batch engine: the messages-against-error trade-off (``etswarm sweep``).

    Parameters
    ----------
    scenario : what :func:`load` takes; ``overrides``, ``trigger``, ``tasks`` change it as :func:`load`'s do.
    params : ``{key: values}``; values a list or a spec ``"start:stop:count"``, ``"log:start:stop:count"``,
        ``"0.1,0.3"``; several keys form a grid.
    seeds : an int K (seeds 0..K-1) or a list: every point over those seeds (rows are then their means).
    jobs : worker processes; backend ``"local"`` or ``"ray"``.
    objective : the error figure the front and the best point are chosen on.
    budget : ``{figure: max}`` the best point must keep (default: integral error within 1.5 x the smallest).
    out : a folder to write the sweep's files into (``sweep.csv``, ``best.toml``, ``pareto.png``); True: a fresh
        one under ``sweeps/``.
    wait : False: ``pareto.png`` is drawn by a process of its own after this returns (the folder holds
        ``.pending`` until it is; ``summary["pareto_pending"]`` says so), as ``etswarm sweep`` does.

    Returns
    -------
    Table : a row per point (the swept keys, then each point's figures, ``pareto``, ``error``); its
        ``summary`` holds ``best`` (row index or None), ``budget``, ``budget_words`` and ``front`` (bool per row).
    """
    from etswarm.engine import sweep as sweeps
    from etswarm.outputs import runfolder

    if jobs < 1:
        raise EtswarmError(f"jobs must be >= 1, got {jobs}")
    params = _params(params)
    if not params:
        raise EtswarmError("give at least one parameter to sweep")
    seed_list = list(range(seeds)) if isinstance(seeds, int) else (list(seeds) if seeds else None)
    budget = dict(budget or {})
    points = sweeps.build_points(scenario, params, overrides=list(overrides), trigger=trigger, tasks=tasks,
                                 seeds=seed_list, frame_bytes=frame_bytes)
    keys_ = [k for k, _ in params]
    first = next(p for p in points if p.scn is not None).scn
    folder = helper = None
    drawn = True
    if out is True:
        folder = runfolder.new_run_dir("sweeps", f"{first.name}-sweep")
    elif out is not None:
        folder = runfolder.fresh_out(out)
        folder.mkdir(parents=True, exist_ok=True)
    if folder is not None and wait:
        helper = runfolder.PlotHelper.start(folder)  # its matplotlib import overlaps the runs
    call, bar = _bar(progress, unit="points")
    try:
        try:
            rows = sweeps.run(points, jobs=jobs, backend=backend, progress=call)
        finally:
            if bar is not None:
                bar.close()
        all_rows = rows
        if seed_list:
            rows = sweeps.aggregate(rows, keys_)
        front = sweeps.front_mask(rows, objective)
        detect = objective in sweeps.DETECTION_FIGURES
        limits, words = ((budget, ", ".join(f"{k} <= {v:g}" for k, v in budget.items()) or "none") if detect
                         else sweeps.budget_of(rows, budget))
        best = sweeps.best_point(rows, limits, objective=objective)
        best_point = None
        if best is not None:
            best_point = next(p for p in points if p.scn is not None and all(
                repr(p.values[k]) == repr(rows[best][k]) for k in keys_))
        if folder is not None:
            from etswarm.engine.summary import describe
            from etswarm.outputs import sweeps as files

            if seed_list:
                files.write_csv(folder / "sweep_seeds.csv", all_rows, keys_)
            files.write_csv(folder / "sweep.csv", rows, keys_, front=front)
            if best_point is not None:
                files.write_best(folder / "best.toml", best_point, words)
            if not wait:  # started now: drawing later, it would only have taken cores from the points
                helper = runfolder.PlotHelper.start(folder, spare_core=False)
            drawn = files.plot_pareto(folder / "pareto.png", rows, keys_, error_key=objective, helper=helper,
                                      best=best, budget=limits, formats=formats, wait=wait,
                                      title=f"{first.name}: {len(rows)} points"
                                            f"{f' x {len(seed_list)} seeds' if seed_list else ''}, "
                                            f"{describe(first.trigger.kind, first.tasks_name)}")
    finally:
        if helper is not None:
            helper.close()
    for r, on in zip(rows, front):
        r["pareto"] = bool(on)
    return Table(rows, summary={"best": best, "budget": limits, "budget_words": words, "front": front.tolist(),
                                "params": params, "best_point": best_point, "folder": folder, "seeds": seed_list,
                                "objective": objective, "pareto_pending": not drawn})


def ensemble(scenario, seeds=10, *, jobs: int = 1, progress=False, out=None, plots: bool = True,
             formats=("png",)) -> Table:
    """The scenario over many seeds (``etswarm simulate --seeds``): every draw of a run comes from its seed.

    Parameters
    ----------
    scenario : what :func:`load` takes. seeds : an int K (seeds 0..K-1) or a list.
    jobs : worker processes. out : a folder to write the ensemble into (``ensemble.csv``, ``summary.json``,
        ``timeseries.npz``, ``plots/ensemble_errors.png``).

    Returns
    -------
    Table : a row per seed (its figures); ``summary`` holds each figure's ``{n, mean, std, ci95}`` under
        ``figures`` and ``series``, the errors over time per seed, (S, K+1) [m].
    """
    from etswarm.engine import ensemble as ensembles
    from etswarm.outputs import runfolder

    seed_list = list(range(seeds)) if isinstance(seeds, int) else list(seeds)
    if not seed_list:
        raise EtswarmError("give at least one seed")
    if jobs < 1:
        raise EtswarmError(f"jobs must be >= 1, got {jobs}")
    call, bar = _bar(progress, unit="seeds")
    try:
        ens = ensembles.run(scenario, seed_list, jobs=min(jobs, len(seed_list)), progress=call)
    finally:
        if bar is not None:
            bar.close()
    summary = ens.summary()
    if out is not None:
        summary = runfolder.write_ensemble(ens, runfolder.fresh_out(out), plots=plots, formats=formats)
    summary["series"] = ens.series
    summary["same_everywhere"] = ensembles.same_everywhere(ens)
    return Table(ens.rows, summary=summary)


def launch(scenario="thesis", *, mode: str = "lockstep", out=None, insecure: bool = False, quiet: bool = True,
           plots: bool = True, recording: bool = True, hosts=None, port: int | None = None,
           agent_timeout_s: float | None = None, say=None, **options) -> Run:
    """Run the scenario as real processes over Zenoh (``etswarm launch``): a plant server and one agent process
    per robot (or per ``agents_per_process=K`` robots, each still its own session and identity), on this machine (or on ``hosts`` network namespaces), lockstep (the same numbers as
    :func:`simulate`, bit for bit) or realtime (on the wall clock). Waits for the run and returns it, read back
    from its folder.

    Parameters
    ----------
    scenario : what :func:`load` takes (a Scenario or a dict is written to a file for the processes).
    mode : ``"lockstep"`` or ``"realtime"``. out : the run folder (default: a fresh one under ``runs/``).
    insecure : plain TCP without identities or access control (default: TLS, per-run identities).
    quiet, plots, recording : progress bar off; figures and the rerun recording on.
    hosts : run the processes on this many network-namespace hosts (root only).
    say : ``say(text, err=True)`` for what the launch tells (default: stderr).
    **options : any other option of ``etswarm launch`` by its name (:class:`etswarm.app.launch.LaunchOptions`:
        ``serve_web="127.0.0.1"``, ``keep_credentials=True`` ...).
    """
    import dataclasses
    import shutil
    import tempfile

    from etswarm.app.launch import LaunchOptions, orchestrate
    from etswarm.outputs import runfolder

    known = {f.name for f in dataclasses.fields(LaunchOptions)}
    bad = sorted(set(options) - known)
    if bad:
        raise EtswarmError(f"launch() has no option {bad[0]!r} (its options: {', '.join(sorted(known - {'config'}))})")
    temp = None
    if isinstance(scenario, str | Path):
        config = str(scenario)
        stem = Path(config).stem
    else:  # the processes read a file: the resolved scenario, written out
        import tomli_w

        scn = _scenario(scenario)
        temp = Path(tempfile.mkdtemp(prefix="etswarm-scenario-"))
        config = str(temp / f"{scn.name}.toml")
        Path(config).write_text(f"# resolved scenario (from {scn.source})\n" + tomli_w.dumps(scn.to_dict()))
        stem = scn.name
    folder = Path(out) if out is not None else runfolder.new_run_dir("runs", f"{stem}-{mode}")
    options.setdefault("wait", True)  # the returned run's folder holds its figures (the command draws them later)
    opts = LaunchOptions(config=config, mode=mode, out=str(folder), insecure=insecure, quiet=quiet,
                         no_plots=not plots, no_rerun=not recording, hosts=hosts, port=port,
                         agent_timeout=agent_timeout_s, **options)
    try:
        status = orchestrate.launch(opts, **({"say": say} if say is not None else {}))
    finally:
        if temp is not None:
            shutil.rmtree(temp, ignore_errors=True)
    if not (folder / "summary.json").exists():
        raise EtswarmError(f"the launch ended with status {status} and wrote no run folder")
    return open_run(folder)


def examples(copy_to=None, names=None) -> list:
    """The bundled scenarios' names (``etswarm examples``); with ``copy_to``, copy ``names`` (default: all) into
    that folder to edit, and return the files written."""
    from etswarm.scenario import bundled

    if copy_to is None:
        return bundled.names()
    return bundled.copy_out(list(names or bundled.names()), copy_to)

