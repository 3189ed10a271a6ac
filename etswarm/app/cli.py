"""``etswarm simulate | analyze | report | launch | sweep | ...`` — the command line: it parses and calls.

What each command does is :mod:`etswarm.app.commands` (over the Python API, :mod:`etswarm.app.api`). Every
user error prints one line, ``etswarm: error: ...``, and exits with 2.
"""

from __future__ import annotations

import argparse
import logging
import os
import shlex
import signal
import sys

from etswarm.app import procargs
from etswarm.errors import EtswarmError
from etswarm.scenario.model import TRIGGER_KINDS as TRIGGERS

logger = logging.getLogger(__name__)

EXIT_USAGE = 2
EXIT_INTERRUPTED = 130
EXIT_BROKEN_PIPE = 141  # as a process killed by SIGPIPE


def _scenario_args(p: argparse.ArgumentParser, *, trigger: bool = True) -> None:
    p.add_argument("config", help="scenario TOML file, or a bundled scenario's name (etswarm examples lists them)")
    if trigger:
        p.add_argument("--trigger", metavar="KIND", help="override trigger.kind: " + ", ".join(TRIGGERS)
                       + ", or a plug-in module:function (docs/guide/plugins.md)")
    p.add_argument("--tasks", choices=["both", "centroid", "formation"], help="which tasks are active")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override any config key; VALUE is read as TOML (a bare word is a string); repeatable")
    p.add_argument("--memory-budget", default=None, metavar="SIZE",
                   help="refuse runs, sweeps and analyses needing more memory than this (e.g. 8GiB; default half "
                        "of the machine's memory, or $ETSWARM_MEMORY_BUDGET)")


def _group_size(text: str) -> int:
    try:
        k = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number of agents, got {text!r}") from None
    if not 1 <= k <= procargs.GROUP_MAX:
        raise argparse.ArgumentTypeError(f"between 1 and {procargs.GROUP_MAX} agents per process, got {k}")
    return k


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
    from etswarm.app import commands

    p = procargs.Parser(prog="etswarm", description="Event-triggered controller-observer swarms: batch engine and Zenoh runtime.")
    p.add_argument("-v", "--verbose", action="count", default=0, help="more log output")

    sub = p.add_subparsers(dest="command", required=True, parser_class=procargs.Parser)

    s = sub.add_parser("simulate", help="run a scenario in the batch engine and write a run folder")
    _scenario_args(s)
    s.add_argument("--out", help="run folder (default: a fresh one under runs/)")
    s.add_argument("--quiet", action="store_true", help="no progress bar")
    s.add_argument("--no-plots", action="store_true", help="skip drawing plots (etswarm report draws them later)")
    s.add_argument("--wait", action="store_true",
                   help="write the figures and the recording before returning (default: in the background once the "
                        "data is written; ETSWARM_WAIT=1 does the same)")
    procargs.add_format(s)
    s.add_argument("--seeds", type=int, default=None, metavar="K",
                   help="run the scenario over K seeds (every draw of a run comes from its seed): an ensemble folder "
                        "with each seed's figures, their mean, std and 95 %% interval")
    s.add_argument("--seed-start", type=int, default=0, help="the first seed of --seeds (default 0)")
    s.add_argument("--jobs", type=int, default=os.cpu_count() or 1,
                   help="worker processes for --seeds (default: all cores)")
    procargs.add_viewer(s)
    _web_flag(s)
    s.set_defaults(func=commands.simulate)

    a = sub.add_parser("analyze", help="design-time analysis: connectivity, spectra, lambda_M, mu")
    _scenario_args(a)
    a.add_argument("--json", action="store_true", help="print one JSON object")
    a.set_defaults(func=commands.analyze)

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
    la.add_argument("--agents-per-process", type=_group_size, default=None, metavar="K",
                    help="run K agents in each agent process, each still its own robot on the wire (its own "
                         "session, identity and access rules; default: [deployment] agents_per_process, 1)")
    la.add_argument("--quiet", action="store_true", help="no progress bar")
    la.add_argument("--no-plots", action="store_true")
    la.add_argument("--wait", action="store_true",
                    help="draw the figures before returning (default: in the background once the run folder's data "
                         "is written; also ETSWARM_WAIT=1)")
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
    la.set_defaults(func=commands.launch)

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
    sw.add_argument("--wait", action="store_true",
                    help="draw pareto.png before returning (default: in the background once sweep.csv and best.toml "
                         "are written; ETSWARM_WAIT=1 does the same)")
    sw.set_defaults(func=commands.sweep)

    cr = sub.add_parser("credentials", help="issue a run's identities ahead of time (a deployment across machines)")
    _scenario_args(cr, trigger=False)
    cr.add_argument("--out", required=True, help="a fresh directory for them (made private: mode 0700)")
    cr.add_argument("--host", action="append", default=[], metavar="ADDR",
                    help="an address or name the processes listen on (the certificates name it); repeatable")
    cr.set_defaults(func=commands.credentials)

    ch = sub.add_parser("channel", help="the scenario's shared medium on its own, against its closed form "
                                        "(docs/guide/channel.md)")
    _scenario_args(ch, trigger=False)
    ch.add_argument("--stations", type=int, default=None, metavar="N", help="stations on the medium (default: "
                                                                           "the team's size)")
    ch.add_argument("--saturated", action="store_true", help="every station always has a frame waiting")
    ch.add_argument("--load", default=None, metavar="P1,P2,...",
                    help="loads: slotted ALOHA, the probability a station sends in a slot; CSMA and TDMA, the "
                         "probability a new frame arrives at a station in a slot")
    ch.add_argument("--frames", type=int, default=200_000, help="how long: this many frames' airtime "
                                                                "(default 200000)")
    ch.add_argument("--out", default=None, help="a fresh folder (default runs/channel-MAC-N-TIME)")
    procargs.add_format(ch)
    ch.set_defaults(func=commands.channel)

    cu = sub.add_parser("cleanup", help="remove what killed launches left: network namespaces and links of "
                                        "--hosts runs, credential directories")
    cu.set_defaults(func=commands.cleanup)

    c = sub.add_parser("compare", help="a table of runs' summaries and overlay plots of their errors")
    c.add_argument("run_dirs", nargs="+", metavar="RUN_DIR")
    c.add_argument("--out", help="folder for the overlay plots (default: a fresh one under runs/)")
    c.add_argument("--csv", metavar="FILE", help="write the table as CSV (a figure's 95 %% interval in two columns)")
    c.add_argument("--json", metavar="FILE", help="write the table as JSON")
    c.add_argument("--no-plots", action="store_true", help="the table only")
    procargs.add_format(c)
    c.set_defaults(func=commands.compare)

    ex = sub.add_parser("examples", help="list the bundled scenarios, or copy them out to edit")
    ex.add_argument("names", nargs="*", metavar="NAME", help="the bundled scenarios to copy (default: all, with --to)")
    ex.add_argument("--to", default=None, metavar="DIR", help="copy them (and the files they include) into DIR")
    ex.set_defaults(func=commands.examples)

    r = sub.add_parser("report", help="(re)draw the plots of a run folder")
    r.add_argument("run_dir")
    procargs.add_format(r)
    r.set_defaults(func=commands.report)
    return p


def main(argv=None) -> int:
    try:
        signal.signal(signal.SIGINT, signal.default_int_handler)  # from here on Ctrl-C is a KeyboardInterrupt
        from etswarm.runtime import stopping

        stopping.interrupts_survive_callbacks()  # (also inside numba's compiler's callbacks)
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
