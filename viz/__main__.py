"""``python -m viz merge OUT RUN_ID N PART...``: merge the per-process rerun parts of a run into one recording."""

import shutil
import sys
from pathlib import Path

from etswarm import stopping


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) < 4 or argv[0] != "merge":
        print("usage: python -m viz merge OUT.rrd RUN_ID N_ROBOTS PART.rrd ...", file=sys.stderr)
        return 2
    from viz.rerun_log import merge_parts

    out, run_id, n = Path(argv[1]), argv[2], int(argv[3])
    parts = []
    for p in map(Path, argv[4:]):  # files, or folders of parts
        parts += sorted(p.glob("*.rrd")) if p.is_dir() else [p]
    if merge_parts(parts, out, run_id, n) is None:
        return 1
    for d in {p.parent for p in parts} | {Path(a) for a in argv[4:] if Path(a).is_dir()}:
        if d.name == "rerun":
            shutil.rmtree(d, ignore_errors=True)
    print(f"recording: {out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    stopping.single_threaded_maths()  # (a merge is one of several processes at the end of a launch)
    stopping.exit_now(main())
