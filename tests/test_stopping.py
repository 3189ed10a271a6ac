"""The plant's and agents' stop request: a signal only sets a flag, check() raises it where it is handled."""

import subprocess
import sys

from conftest import ROOT

PROBE = r"""
import os, signal, sys, threading
from etswarm import stopping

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
