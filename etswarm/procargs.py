"""Command-line arguments shared by the plant and agent processes (no I/O)."""

from __future__ import annotations

import argparse
from pathlib import Path

DEFAULT_PORT = 7447
ROOT = Path(__file__).resolve().parents[1]
DEFAULT_SESSION = ROOT / "config" / "zenoh-session.json5"


def child_env(base=None) -> dict:
    """The environment for a process this one starts (plant, agent, plot helper): ``base`` (default: this
    process's) with the project's root first on ``PYTHONPATH``, so the child runs the same code."""
    import os

    env = dict(os.environ if base is None else base)
    env["PYTHONPATH"] = str(ROOT) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    return env


def add_scenario(p: argparse.ArgumentParser) -> None:
    p.add_argument("config", help="scenario TOML file")
    p.add_argument("--trigger", choices=["always", "periodic", "estimation_error", "lyapunov"])
    p.add_argument("--tasks", choices=["both", "centroid", "formation"])
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")


def add_transport(p: argparse.ArgumentParser) -> None:
    p.add_argument("--run", default=None, help="run id: namespaces every key (default: fresh for the plant)")
    p.add_argument("--zenoh-config", default=str(DEFAULT_SESSION), help="Zenoh JSON5 session file")
    p.add_argument("--mode", choices=["lockstep", "realtime"], default="lockstep",
                   help="lockstep (exact, simulated time) or realtime (the wall clock, SPEC §6)")
    p.add_argument("--listen", action="append", default=[], metavar="ENDPOINT", help="Zenoh endpoint to listen on")
    p.add_argument("--rerun-part", default=None, metavar="PATH", help="save this process's part of the recording here")
    from viz import rerun_log  # --connect ENDPOINT (Zenoh) or --connect [URL] (rerun), --save, --spawn ...

    rerun_log.add_args(p, zenoh=True)


def rerun_stream(args, run_id: str, n_robots: int):
    """This process's recording stream: a live viewer if asked, its part file if given, else none."""
    from viz import rerun_log

    live = bool(args.rerun_connect or args.spawn or args.serve)
    save = args.rerun_part or (args.save if live else None)
    if not (live or save):
        return None
    return rerun_log.open_stream(run_id, n_robots=n_robots, save=save, connect=args.rerun_connect,
                                 spawn=args.spawn, serve=args.serve, headless=args.headless)
