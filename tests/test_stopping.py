"""The plant's and agents' stop request: a signal only sets a flag, check() raises it where it is handled."""

import subprocess
import sys

from conftest import ROOT

PROBE = r"""
import os, signal, sys, threading
from etswarm.runtime import stopping

stopping.install(sigterm_exit=143 if sys.argv[1] == "agent" else None)
os.kill(os.getpid(), getattr(signal, sys.argv[2]))
x = sum(range(100000))  # code that runs on: the signal raised nothing here
assert stopping.requested.is_set()
try:
    stopping.check()
except KeyboardInterrupt:
    print("KeyboardInterrupt")
except SystemExit as e:
    print("SystemExit", e.code)
try:  # raised again until handled: the request cannot be lost
    stopping.wait(threading.Event(), 5.0)
except BaseException as e:
    print("again", type(e).__name__)
"""


def _probe(role, sig):
    out = subprocess.run([sys.executable, "-c", PROBE, role, sig], capture_output=True, text=True, cwd=ROOT, timeout=30)
    assert out.returncode == 0 and "Traceback" not in out.stderr, out.stderr
    return out.stdout.split("\n")[:2]


def test_a_signal_is_raised_by_check_not_where_it_lands():
    assert _probe("plant", "SIGINT") == ["KeyboardInterrupt", "again KeyboardInterrupt"]
    assert _probe("plant", "SIGTERM") == ["KeyboardInterrupt", "again KeyboardInterrupt"]
    assert _probe("agent", "SIGTERM") == ["SystemExit 143", "again SystemExit"]
    assert _probe("agent", "SIGINT") == ["KeyboardInterrupt", "again KeyboardInterrupt"]


ENTRY = r"""
import atexit, os, sys, threading, time
from etswarm.runtime import stopping

out = sys.argv[1]


def main():
    with open(out + "/env", "w") as f:  # set before main's imports, an explicit value kept
        f.write(os.environ["OPENBLAS_NUM_THREADS"] + " " + os.environ["OMP_NUM_THREADS"])
    atexit.register(lambda: open(out + "/atexit", "w").write("ran"))

    def late():
        time.sleep(0.3)
        open(out + "/thread", "w").write("done")

    threading.Thread(target=late).start()
    print("printed, not yet flushed", end="")
    return 3


stopping.run_main(lambda: main, "probe")
"""


def test_a_process_entry_exits_with_its_status_once_its_work_is_out(tmp_path):
    """run_main skips the interpreter's teardown, but not what a normal exit does for the files: threads are
    waited for, atexit handlers run, stdout is flushed; the maths libraries get one thread unless told."""
    env = {**__import__("os").environ, "OMP_NUM_THREADS": "2"}
    env.pop("OPENBLAS_NUM_THREADS", None)
    out = subprocess.run([sys.executable, "-c", ENTRY, str(tmp_path)], capture_output=True, text=True, cwd=ROOT,
                         timeout=30, env=env)
    assert out.returncode == 3, out.stderr
    assert out.stdout == "printed, not yet flushed"
    assert (tmp_path / "thread").read_text() == "done"
    assert (tmp_path / "atexit").read_text() == "ran"
    assert (tmp_path / "env").read_text() == "1 2"


def test_an_exit_that_is_not_exit_now_keeps_its_status(tmp_path):
    """With the fast exit armed, a plain sys.exit (argparse's error, say) still leaves with its own status."""
    code = "from etswarm.runtime import stopping\nstopping.arm_fast_exit()\nimport sys\nsys.exit(2)\n"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=30)
    assert out.returncode == 2, out.stderr


CALLBACK = """
import ctypes, sys, time
from etswarm.runtime import stopping
if sys.argv[1] == "kept":
    stopping.interrupts_survive_callbacks()
def cb():
    raise KeyboardInterrupt  # (what a Ctrl-C inside llvmlite's callback, numba compiling, amounts to)
try:
    ctypes.CFUNCTYPE(None)(cb)()
    for _ in range(200):
        time.sleep(0.01)
    print("lost")
except KeyboardInterrupt:
    print("interrupted")
"""


def test_a_ctrl_c_inside_a_ctypes_callback_is_raised_again_not_printed_and_lost():
    """A Ctrl-C during the first run's compile may land in a ctypes callback: Python prints it as an ignored
    exception with a traceback and drops it. With the hook the CLI installs it comes back, quietly."""
    out = {}
    for how in ("kept", "default"):
        p = subprocess.run([sys.executable, "-c", CALLBACK, how], capture_output=True, text=True, cwd=ROOT,
                           timeout=60)
        out[how] = (p.stdout.strip(), p.stderr)
    assert out["kept"] == ("interrupted", ""), out["kept"]
    assert out["default"][0] == "lost" and "Traceback" in out["default"][1]  # (what it guards against)
