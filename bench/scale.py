"""The cost of each part of a run as the team grows (issue 28): N = 4 ... 1024, a log-log figure, the fitted
exponents, and the issue's goals for the batch engine and ``etswarm analyze``.

The team is ``config/swarm-256.toml``'s at every N: 3-D, drawn uniformly in a cube whose side grows as N^(1/3)
(the same density, so about the same number of neighbours), a random geometric graph of 2 m repaired to be
strongly connected, a sphere formation. Each part is the difference of two engine runs of the same steps
(engine wall time, ``wall_time_s``, after a warm-up, median of ``--repeat``; from
:data:`etswarm.engine.batch.THREADS_MIN_ROBOTS` robots on with the observer step on threads, as a run of its own):

- observer + controller: the ``always`` trigger without history (every agent broadcasts every step);
- trigger: ``estimation_error`` against ``periodic`` with a period longer than the run (no broadcast);
- link model: loss 0.1 and a 2-step delay against the perfect network;
- recording: with the per-step history and the kept estimates against without (a sweep's lean mode);
- design (λ_M, robot blocks): :func:`etswarm.maths.analysis.design`;
- transport (``--transport-sizes``, up to 256): a launched lockstep tick of the same team with nothing
  computed, ``bench/bare_scale.py`` (the launch's processes, 8 of N/8 robots, secure sessions, links along
  the graph, every robot broadcasting every tick): wall time per tick on the machine's cores, not a share of
  a batch step, with the CPU it takes.

Prints figures, writes ``--png`` (default bench/scale.png); asserts nothing. The launched runtime's own
figures are in bench/lockstep.py, bench/launch_scale.py and bench/realtime.py.

    python bench/scale.py [--sizes 4,16,64,256,1024] [--transport-sizes 4,16,64,256] [--repeat 3]
"""

import argparse
import json
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from etswarm import scenario
from etswarm.engine import batch
from etswarm.maths import analysis

HERE = Path(__file__).resolve().parent


def team(n: int, *, steps: int, trigger="estimation_error", network=None) -> scenario.Scenario:
    data = scenario.read_toml("swarm-256")
    data["robots"]["initial_positions"] = positions(n)
    data["duration"] = steps * data["dt"]
    data["trigger"]["kind"] = trigger
    if trigger == "periodic":
        data["trigger"]["period"] = steps + 10
    if network:
        data["network"] = network
    return scenario.load(data=data)


def engine_s(scn, dsg, repeat: int, *, history: bool = True) -> float:
    times = []
    for _ in range(repeat):
        eng = batch.BatchEngine(scn, dsg=dsg, keep_history=history, threads=batch.threads_pay(scn))
        eng.run()
        times.append(eng.wall_time_s)
    return statistics.median(times)


def positions(n: int) -> dict:
    """``swarm-256``'s initial positions for N robots: the same density (the cube's side as N^(1/3))."""
    half = 5.0 * (n / 256) ** (1 / 3)
    return {"random": "uniform", "count": n, "low": -half, "high": half}


def transport(n: int) -> dict:
    """A bare launched lockstep tick of N robots (``bench/bare_scale.py``): its wall and CPU time [ms]."""
    pos = positions(n)
    ticks = int(max(40, min(3000, 1.2e5 / n ** 1.5)))  # (a few seconds at every N)
    where = f"{{random = 'uniform', count = {n}, low = {pos['low']!r}, high = {pos['high']!r}}}"
    cmd = [sys.executable, str(HERE / "bare_scale.py"), "--config", "swarm-256", "--ticks", str(ticks),
           "--agents-per-process", str(max(1, n // 8)), "--set", f"robots.initial_positions={where}"]
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=900)
    if out.returncode != 0:
        raise SystemExit(f"bench/bare_scale.py failed at N = {n}: {out.stderr.strip().splitlines()[-1:]}")
    got = json.loads(out.stdout.strip().splitlines()[-1])
    cpu = got["plant_cpu_ms_per_tick"] + got["agents_cpu_ms_per_tick"]
    return {"n": n, "wall": 1e3 / got["ticks_per_s"], "cpu": cpu, "processes": got["agent_processes"]}


def steps_for(n: int) -> int:
    return int(max(20, min(2000, 2e8 / (n * n * 60))))  # about a second of engine time at every N


def fit(ns, ys):
    ok = [(n, y) for n, y in zip(ns, ys) if y > 0 and n >= 16]
    if len(ok) < 2:
        return float("nan")
    return float(np.polyfit(np.log([n for n, _ in ok]), np.log([y for _, y in ok]), 1)[0])


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", default="4,16,64,256,1024")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--transport-sizes", default="4,16,64,256",
                    help="team sizes of the bare Zenoh loop (bench/bare_scale.py); '' skips it")
    ap.add_argument("--png", default=str(HERE / "scale.png"))
    args = ap.parse_args()
    sizes = [int(s) for s in args.sizes.split(",")]
    t_sizes = [int(s) for s in args.transport_sizes.split(",") if s.strip()]

    t0 = time.perf_counter()
    warm = team(4, steps=10)
    for threads in (False, True):  # (every kernel the sizes below run, on threads too: compiled before timing)
        for trig in ("always", "estimation_error", "periodic"):
            for history in (True, False):
                batch.BatchEngine(team(4, steps=10, trigger=trig), keep_history=history, threads=threads).run()
        batch.BatchEngine(team(4, steps=10, network={"loss": 0.1, "delay_steps": 2}), threads=threads).run()
    batch.BatchEngine(warm, keep_history=False).run()
    print(f"warm-up (kernel cache / compile): {time.perf_counter() - t0:.1f} s")

    rows = []
    print(f"\n{'N':>5} {'steps':>6} {'design s':>9} {'obs+ctl ms':>11} {'trigger ms':>11} {'links ms':>9} "
          f"{'record ms':>10} {'run ms/step':>12}")
    for n in sizes:
        k = steps_for(n)
        base = team(n, steps=k)
        t = time.perf_counter()
        dsg = analysis.design(base)
        t_design = time.perf_counter() - t
        always = team(n, steps=k, trigger="always")
        never = team(n, steps=k, trigger="periodic")
        lossy = team(n, steps=k, network={"loss": 0.1, "delay_steps": 2})
        full = engine_s(base, dsg, args.repeat)
        lean = engine_s(base, dsg, args.repeat, history=False)
        quiet = engine_s(never, dsg, args.repeat, history=False)
        obs = engine_s(always, dsg, args.repeat, history=False)
        links = engine_s(lossy, dsg, args.repeat)
        per = lambda s: 1e3 * s / (k + 1)  # noqa: E731 [ms per step]
        row = {"n": n, "steps": k, "design_s": t_design, "observer": per(obs), "trigger": per(max(lean - quiet, 0)),
               "links": per(max(links - full, 0)), "recording": per(max(full - lean, 0)), "run": per(full)}
        rows.append(row)
        print(f"{n:5d} {k:6d} {t_design:9.2f} {row['observer']:11.3f} {row['trigger']:11.3f} {row['links']:9.3f} "
              f"{row['recording']:10.3f} {row['run']:12.3f}")
        sys.stdout.flush()

    ns = [r["n"] for r in rows]
    print("\nfitted exponent of each part's cost per step (log-log, N >= 16): cost ~ N^a")
    for part in ("observer", "trigger", "links", "recording", "run", "design_s"):
        print(f"  {part:10s} a = {fit(ns, [r[part] for r in rows]):.2f}")

    trows = []
    if t_sizes:
        print(f"\n{'N':>5} {'agent processes':>16} {'transport ms/tick':>18} {'its CPU ms/tick':>16}   (bare Zenoh "
              "lockstep loop, secure, nothing computed)")
        for n in t_sizes:
            r = transport(n)
            trows.append(r)
            print(f"{n:5d} {r['processes']:16d} {r['wall']:18.2f} {r['cpu']:16.2f}")
            sys.stdout.flush()
        tn = [r["n"] for r in trows]
        print(f"  fitted exponent (N >= 16): wall a = {fit(tn, [r['wall'] for r in trows]):.2f}, "
              f"CPU a = {fit(tn, [r['cpu'] for r in trows]):.2f}")

    print("\ngoals (2 cores):")
    by_n = {r["n"]: r for r in rows}
    if 256 in by_n:
        r = by_n[256]
        est = r["design_s"] + r["run"] * 12001 / 1e3
        print(f"  N = 256, 12 s at 1 ms: about {est:.0f} s (design {r['design_s']:.1f} s + {r['run']:.2f} ms x 12 001 "
              f"steps; goal <= 20 s)")
        t = time.perf_counter()
        analysis.report(team(256, steps=10))
        print(f"  etswarm analyze at N = 256 (its analysis): {time.perf_counter() - t:.1f} s (goal <= 5 s)")
    if 1024 in by_n:
        r = by_n[1024]
        est = r["design_s"] + r["run"] * 1001 / 1e3
        print(f"  N = 1024, 1 s at 1 ms: about {est:.0f} s (design {r['design_s']:.1f} s + {r['run']:.2f} ms x 1001 "
              f"steps; goal <= 60 s)")

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.5))
    for part, label in (("run", "whole step (with recording)"), ("observer", "observer + controller (always)"),
                        ("trigger", "estimation-error trigger"), ("links", "link model (loss, delay)"),
                        ("recording", "recording")):
        ys = [r[part] for r in rows]
        a = fit(ns, ys)
        kept = [(n, y) for n, y in zip(ns, ys) if y > 0]  # (a part measured as a difference may vanish in noise)
        if kept:
            ax.loglog(*zip(*kept), "o-", label=f"{label}, N^{a:.2f}" if np.isfinite(a) else f"{label} (in the noise)")
    if trows:
        tn, ys = [r["n"] for r in trows], [r["wall"] for r in trows]
        a = fit(tn, ys)
        ax.loglog(tn, ys, "s--", color="0.3", label=f"transport: a launched tick, nothing computed, N^{a:.2f}")
    ax.set_xlabel("robots N")
    ax.set_ylabel("time per batch step, or per launched tick [ms]")
    ax.set_title("Cost of a step as the team grows (3-D random geometric graph, 2 cores)", fontsize=10)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(args.png, dpi=110)
    print(f"\nfigure: {args.png}")


if __name__ == "__main__":
    main()
