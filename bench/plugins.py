"""What a plug-in trigger, the two trigger variants and the robot models cost in the batch engine, against the thesis run.

Prints the engine wall time (the stepping alone, ``wall_time_s``, after a warm-up run of each so compiling is
not counted) of one thesis run (12 001 steps, N = 4) per variant, median of --repeat. Asserts nothing.

    python bench/plugins.py [--repeat 7]
"""

import argparse
import statistics
import sys
import tempfile
import textwrap
from pathlib import Path

import etswarm
from etswarm.engine import batch

# the plug-in the tests hold equal to the built-in trigger
RESTATED = (Path(__file__).resolve().parents[1] / "examples" / "plugins" / "restated.py").read_text()


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=7)
    args = ap.parse_args()
    folder = Path(tempfile.mkdtemp())
    (folder / "bench_restated.py").write_text(textwrap.dedent(RESTATED))
    sys.path.insert(0, str(folder))
    cases = [
        ("thesis (estimation_error, built in)", {}),
        ("the same as a plug-in", {"trigger": "bench_restated:again"}),
        ("dynamic (beta 1, theta 0.1)", {"trigger.dynamic": {"beta": 1.0, "theta": 0.1}}),
        ("checked every 10 steps", {"trigger.check_every": 10}),
        ("unicycle robots", {"robots": {"model": "unicycle"}}),
        ("double-integrator robots", {"robots": {"model": "double_integrator"}}),
    ]
    base = None
    print(f"thesis scenario, 12 001 steps, N = 4: engine wall time, median of {args.repeat}")
    for name, values in cases:
        trigger = values.pop("trigger", None)
        scn = etswarm.load("thesis", trigger=trigger, **values)
        batch.simulate(scn)  # warm-up: load or compile
        times = [batch.simulate(scn).wall_time_s for _ in range(args.repeat)]
        med = statistics.median(times)
        base = base or med
        print(f"  {name:38s} {1e3 * med:8.2f} ms  ({med / base:.2f} x)")


if __name__ == "__main__":
    main()
