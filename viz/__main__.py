"""``python -m viz merge|record|spawn``: the recording processes of a run (rerun is only imported here).

- ``merge OUT RUN_ID N DIMS PART...``: merge the per-process parts of a launched run into one recording;
- ``record RUN_DIR [--save PATH] [--connect URL] [--spawn] [--serve] [--headless] [--rerun-every K] [--until S]
  [--wait]``: a batch run's recording, made from its run folder (with ``--wait``, once told the folder is written);
- ``spawn``: start a rerun viewer on this machine; exit 0 once it accepts connections.
"""

import argparse
import shutil
import sys
from pathlib import Path

from etswarm.runtime import stopping


def merge(argv) -> int:
    if len(argv) < 4:
        print("usage: python -m viz merge OUT.rrd RUN_ID N_ROBOTS DIMS PART.rrd ...", file=sys.stderr)
        return 2
    from viz.rerun_log import merge_parts

    out, run_id, n, dims = Path(argv[0]), argv[1], int(argv[2]), int(argv[3])
    parts = []
    for p in map(Path, argv[4:]):  # files, or folders of parts
        parts += sorted(p.glob("*.rrd")) if p.is_dir() else [p]
    if merge_parts(parts, out, run_id, n, dims) is None:
        return 1
    for d in {p.parent for p in parts} | {Path(a) for a in argv[4:] if Path(a).is_dir()}:
        if d.name == "rerun":
            shutil.rmtree(d, ignore_errors=True)
    print(f"recording: {out}", file=sys.stderr)
    return 0


def record(argv) -> int:
    from etswarm.app import procargs
    from etswarm.outputs import runfolder
    from etswarm import scenario
    from etswarm.errors import EtswarmError

    p = argparse.ArgumentParser(prog="python -m viz record")
    p.add_argument("run_dir")
    procargs.add_viewer(p)
    p.add_argument("--until", type=float, default=None, metavar="SECONDS",
                   help="record the run up to this simulated time only (a viewer then opens at that moment)")
    p.add_argument("--wait", action="store_true",
                   help="import everything, then wait for 'go' on stdin before reading the run folder (the run is "
                        "still being written); end of input: leave without a recording")
    args = p.parse_args(argv)
    if args.wait:
        import rerun  # noqa: F401 (the imports overlap the run)

        from viz import rerun_log  # noqa: F401

        if sys.stdin.readline().strip() != "go":
            return 0
    try:
        _, ts = runfolder.load(args.run_dir)
        scn = scenario.load(Path(args.run_dir) / "config.toml")
    except EtswarmError as exc:
        print(f"viz: error: {exc}", file=sys.stderr)
        return 2
    from viz import rerun_log

    save = args.save or str(Path(args.run_dir) / "recording.rrd")
    rec = rerun_log.open_stream(Path(args.run_dir).name, n_robots=scn.n_robots, dims=scn.dims, save=save,
                                connect=args.rerun_connect, spawn=args.spawn, serve=args.serve,
                                headless=args.headless)
    if rec is not None:
        until = None if args.until is None else int(round(args.until / scn.dt))
        rerun_log.log_run(scn, ts, rec, every=procargs.rerun_every(args, scn.dt), until=until,
                          view_agent=args.view_agent)
    return 0


def spawn(argv) -> int:
    import rerun as rr

    from etswarm.app import procargs
    from viz import rerun_log

    rr.spawn(connect=False, hide_welcome_screen=True)
    return 0 if rerun_log.viewer_reachable(procargs.VIEWER_URL, wait_s=15.0) else 1


COMMANDS = {"merge": merge, "record": record, "spawn": spawn}


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if not argv or argv[0] not in COMMANDS:
        print(f"usage: python -m viz {{{'|'.join(COMMANDS)}}} ...", file=sys.stderr)
        return 2
    return COMMANDS[argv[0]](argv[1:])


if __name__ == "__main__":
    stopping.single_threaded_maths()  # (one of several processes at the end of a run)
    stopping.arm_fast_exit()
    stopping.exit_now(main())
