"""The ``etswarm`` console script: a Ctrl-C while the command line loads is one line, then :func:`etswarm.cli.entry`."""

import os
import signal
import sys


def _interrupted_while_loading(signum, frame):
    sys.stderr.write("etswarm: interrupted\n")
    os._exit(130)


def main() -> None:
    signal.signal(signal.SIGINT, _interrupted_while_loading)  # (etswarm.cli.main installs its own)
    from etswarm import cli

    cli.entry()
