"""Start a plan's processes (the plant, an agent process per group of robots), wait for the plant, leave none behind."""

from __future__ import annotations

import logging
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from etswarm import scenario
from etswarm.app import procargs
from etswarm.app.launch.plan import Plan
from etswarm.errors import PortTaken
from etswarm.maths.analysis import design
from etswarm.outputs import runfolder
from etswarm.runtime import stopping

logger = logging.getLogger(__name__)


def stop(procs, sig, timeout):
    """Send ``sig`` to each process group still running, then wait up to ``timeout`` [s] for all."""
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
    env = stopping.child_env(procargs.child_env(env))  # (each stops once this launcher is gone, even killed)
    with stopping.held_stops():  # (a stop while a process starts is taken once it can: stopping.held_stops)
        plant = subprocess.Popen(plan.on_host("plant", plan.plant_cmd()), env=env, start_new_session=True)
    agents = []
    merge, merging = plan.merge_cmd(), None
    closed = Path(plan.parts_closed) if plan.parts_closed else None
    taken = None
    try:
        groups = plan.groups
        for g in groups:
            with stopping.held_stops():
                agents.append(subprocess.Popen(plan.on_host(g[0], plan.group_cmd(g)), env=env, start_new_session=True))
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
            for g, a in zip(groups, agents):
                if status is None and a.poll() in (2, procargs.EXIT_START_FAILED, procargs.EXIT_PORT_TAKEN):
                    # an agent that cannot even start (bad endpoint, port taken) never joins: end the run now.
                    # (An agent that dies later is the plant's to notice, by liveliness, and to record.)
                    who = f"agent {g[0]}" if len(g) == 1 else f"the agent process of robots {procargs.robot_list(g)}"
                    if a.returncode == procargs.EXIT_PORT_TAKEN:
                        taken = PortTaken(plan.port + g[0], f"{who}'s")
                        stop([plant], signal.SIGKILL, 5.0)  # nothing ran yet: nothing to save
                    else:
                        print(f"etswarm: {who} could not start (status {a.returncode}); stopping the run",
                              file=sys.stderr)
                        stop([plant], signal.SIGTERM, 15.0)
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
        stop([plant], signal.SIGTERM, 15.0)
        if plant.returncode is not None and plant.returncode < 0 and not (Path(plan.out) / "summary.json").exists():
            _plant_died(plan, -plant.returncode)
        return 130
    finally:
        stop(agents, signal.SIGTERM, 3.0)
        stop([plant, *agents], signal.SIGKILL, 2.0)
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
