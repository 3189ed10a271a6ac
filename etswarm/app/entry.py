"""The ``etswarm`` console script: a Ctrl-C while the command line loads is one line, then :func:`etswarm.app.cli.entry`."""

import os
import signal
import sys


def _interrupted_while_loading(signum, frame):
    sys.stderr.write("etswarm: interrupted\n")
    os._exit(130)


def main() -> None:
    signal.signal(signal.SIGINT, _interrupted_while_loading)  # (etswarm.app.cli.main installs its own)
    from etswarm.app import cli

    cli.entry()
