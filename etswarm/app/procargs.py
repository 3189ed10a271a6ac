"""Command-line arguments shared by the command line and the processes of a run (argparse only, no I/O)."""

from __future__ import annotations

import argparse
from pathlib import Path

DEFAULT_PORT = 7447
EXIT_PORT_TAKEN = 98  # a run process whose listen port was taken (the launcher takes the next block)
EXIT_USAGE = 2
EXIT_START_FAILED = 97  # a run process that failed before its sessions were up by an error of its own (a bug)
VIEWER_URL = "rerun+http://127.0.0.1:9876/proxy"  # where a local rerun viewer listens
DEFAULT_SESSION = Path(__file__).resolve().parents[1] / "config" / "zenoh-session.json5"  # package data


def child_env(base=None) -> dict:
    """The environment for a process this one starts (plant, agent, plot helper): a copy of ``base`` (default:
    this process's). The child finds the code where this one did, in the installed package."""
    import os

    return dict(os.environ if base is None else base)


def arg_value(argv, flag: str) -> str | None:
    """The value of ``flag`` in a command line (``--flag V`` or ``--flag=V``), without parsing the rest."""
    for k, a in enumerate(argv):
        if a == flag and k + 1 < len(argv):
            return argv[k + 1]
        if a.startswith(flag + "="):
            return a[len(flag) + 1:]
    return None


class Parser(argparse.ArgumentParser):
    """argparse with one-line errors and exit status 2: ``PROG: error: MESSAGE (see PROG --help)``."""

    def error(self, message):
        prog = self.prog.split()
        head = "etswarm" if prog[0] == "etswarm" else prog[-1]
        self.exit(EXIT_USAGE, f"{head}: error: {message} (see {self.prog} --help)\n")


def positive_seconds(text: str) -> float:
    """An argparse type: a finite duration > 0 [s]."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number of seconds") from None
    if not (v > 0 and v < float("inf")):
        raise argparse.ArgumentTypeError(f"{text!r}: must be a duration > 0 s")
    return v


def port_number(text: str) -> int:
    """An argparse type: a TCP port to listen on (1024..65535; the run takes a block from it)."""
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a port number") from None
    if not 1024 <= v <= 65535:
        raise argparse.ArgumentTypeError(f"{v}: a port must be between 1024 and 65535")
    return v


def robot_ids(text: str) -> list[int]:
    """An argparse type: the robots of an agent process, 1-based: ``5``, ``5-8`` or ``5,6,9`` (at most
    :data:`GROUP_MAX`, each once)."""
    out: list[int] = []
    try:
        for part in str(text).split(","):
            lo, dash, hi = part.strip().partition("-")
            a, b = int(lo), int(hi) if dash else int(lo)
            if b < a or b - a >= GROUP_MAX:
                raise ValueError
            out += range(a, b + 1)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: robots are written 5, 5-8 or 5,6,9") from None
    if not out or min(out) < 1 or len(set(out)) != len(out) or len(out) > GROUP_MAX:
        raise argparse.ArgumentTypeError(f"{text!r}: robots are numbered from 1, each once, at most {GROUP_MAX}")
    return out


GROUP_MAX = 1024  # the most agents one process runs ([deployment] agents_per_process)


def robot_list(robots) -> str:
    """``robot_ids``'s text of a list of robots: consecutive runs as ``a-b`` (``[5, 6, 7, 9]`` -> ``5-7,9``)."""
    parts, run = [], []
    for r in list(robots) + [None]:
        if run and (r is None or r != run[-1] + 1):
            parts.append(str(run[0]) if len(run) == 1 else f"{run[0]}-{run[-1]}")
            run = []
        if r is not None:
            run.append(r)
    return ",".join(parts)


FIGURE_FORMATS = ("png", "pdf", "svg")  # what --format may ask for (PNG is always written)


def figure_formats(text: str) -> list[str]:
    """An argparse type: ``png,pdf,svg`` -> the formats every figure is written in, PNG first."""
    asked = [f.strip().lower() for f in text.split(",") if f.strip()]
    bad = [f for f in asked if f not in FIGURE_FORMATS]
    if bad or not asked:
        raise argparse.ArgumentTypeError(f"{text!r}: figure formats are a comma list of {', '.join(FIGURE_FORMATS)}")
    return ["png"] + [f for f in dict.fromkeys(asked) if f != "png"]


def add_format(p: argparse.ArgumentParser) -> None:
    p.add_argument("--format", type=figure_formats, default=["png"], metavar="png,pdf,svg",
                   help="write every figure in these formats too (PNG always; e.g. png,pdf for print)")


def add_scenario(p: argparse.ArgumentParser) -> None:
    p.add_argument("config", help="scenario TOML file")
    p.add_argument("--trigger", metavar="KIND", help="override trigger.kind: always, periodic, estimation_error, "
                                                   "lyapunov, or a plug-in module:function")
    p.add_argument("--tasks", choices=["both", "centroid", "formation"])
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")


def add_transport(p: argparse.ArgumentParser, *, per_robot: bool = False) -> None:
    """The Zenoh and security flags of a run process; ``per_robot``: an agent process, which may run a group of
    robots and then takes ``--listen``, ``--credentials`` and ``--rerun-part`` once per robot."""
    p.add_argument("--run", default=None, help="run id: namespaces every key (default: fresh for the plant)")
    p.add_argument("--zenoh-config", default=str(DEFAULT_SESSION), help="Zenoh JSON5 session file")
    p.add_argument("--mode", choices=["lockstep", "realtime"], default="lockstep",
                   help="lockstep (exact, simulated time) or realtime (the wall clock, docs/guide/launch.md)")
    p.add_argument("--no-realtime-priority", action="store_true",
                   help="realtime mode: leave the scheduling as it is (by default the clock and the transport's "
                        "threads run at a realtime priority where the OS permits)")
    p.add_argument("--listen", action="append", default=[], metavar="ENDPOINT", help="Zenoh endpoint to listen on")
    p.add_argument("--rerun-part", default=[] if per_robot else None, action="append" if per_robot else "store",
                   metavar="PATH", help="save this process's part of the recording here"
                   + (" (once per robot of a group)" if per_robot else ""))
    g = p.add_argument_group("security (one of them)")
    g.add_argument("--credentials", default=[] if per_robot else None, action="append" if per_robot else "store",
                   metavar="DIR",
                   help="the run's identities (etswarm credentials): TLS links with mutual authentication and access "
                        "control derived from the graph" + (" (once per robot of a group, each its own folder)"
                                                            if per_robot else ""))
    g.add_argument("--insecure", action="store_true", help="plain TCP links, no identities, no access control")
    add_viewer(p, zenoh=True)  # --connect ENDPOINT (Zenoh) or --connect [URL] (rerun), --save, --spawn ...


class ConnectAction(argparse.Action):
    """``--connect [URL]``: rerun's viewer URL, or (where the process also speaks Zenoh) a Zenoh endpoint.

    With no value, or a value that starts with ``rerun`` or ``http``, it is
    rerun's ``--connect``; anything else (``tcp/127.0.0.1:7447``) is appended
    to the Zenoh ``--connect`` endpoints.
    """

    def __call__(self, parser, namespace, value, option_string=None):
        if value is None or str(value).startswith(("rerun", "http")):
            namespace.rerun_connect = value or "default"
        elif getattr(namespace, "zenoh_endpoints_allowed", False):
            namespace.connect = list(getattr(namespace, "connect", None) or []) + [value]
        else:
            parser.error(f"--connect {value}: not a rerun URL (rerun+http://...)")


def add_viewer(p: argparse.ArgumentParser, *, zenoh: bool = False) -> None:
    """rerun's own flags (as ``rr.script_add_args``: --connect, --save, --serve, --headless) plus --spawn,
    --rerun-every and --no-rerun. With ``zenoh``, ``--connect ENDPOINT`` also keeps meaning a Zenoh endpoint."""
    g = p.add_argument_group("rerun viewer")
    g.add_argument("--connect", nargs="?", action=ConnectAction, dest="connect", default=[], metavar="URL",
                   help="stream to a running rerun viewer (default rerun+http://127.0.0.1:9876/proxy)"
                   + ("; a Zenoh endpoint (tcp/HOST:PORT) is a Zenoh peer to connect to" if zenoh else ""))
    g.add_argument("--save", metavar="PATH", help="save the recording to PATH (default: RUN/recording.rrd)")
    g.add_argument("--serve", action="store_true", help="serve the recording to web viewers (gRPC)")
    g.add_argument("--headless", action="store_true", help="do not open a viewer (with --serve)")
    g.add_argument("--spawn", action="store_true", help="start a rerun viewer and stream to it")
    g.add_argument("--rerun-every", type=int, default=None, metavar="K",
                   help="log every K-th step (default: about 100 Hz of simulated time)")
    g.add_argument("--no-rerun", action="store_true", help="no recording at all (not even RUN/recording.rrd)")
    g.add_argument("--view-agent", default=None, metavar="I",
                   help="the estimates the recording shows: agent I's view of the team, or 'all' (default: all "
                        f"up to {VIEW_ALL_MAX} robots, agent 1's for a larger team)")
    p.set_defaults(rerun_connect=None, zenoh_endpoints_allowed=zenoh)


VIEW_ALL_MAX = 32  # up to this many robots a recording shows every agent's estimates by default (N² points a frame)


def view_agents(value, n_robots: int) -> list[int]:
    """The 0-based agents whose estimates a recording shows, from ``--view-agent`` (None, ``all`` or 1..N)."""
    from etswarm.errors import EtswarmError

    if value is None:
        return list(range(n_robots)) if n_robots <= VIEW_ALL_MAX else [0]
    if str(value).strip().lower() == "all":
        return list(range(n_robots))
    try:
        i = int(value)
    except ValueError:
        raise EtswarmError(f"--view-agent must be a robot 1..{n_robots} or 'all', got {value!r}") from None
    if not 1 <= i <= n_robots:
        raise EtswarmError(f"--view-agent must be a robot 1..{n_robots} or 'all', got {i}")
    return [i - 1]


VIEWER_FRAME_S = 0.02  # default frame period of a recording [s of simulated time]: 50 frames a simulated second


def rerun_every(args, dt: float) -> int:
    """The recording's frame period [steps]: ``--rerun-every``, or about :data:`VIEWER_FRAME_S`."""
    k = getattr(args, "rerun_every", None)
    if k is not None and k < 1:
        from etswarm.errors import EtswarmError

        raise EtswarmError(f"--rerun-every must be >= 1, got {k}")
    return k or max(1, int(round(VIEWER_FRAME_S / dt)))
