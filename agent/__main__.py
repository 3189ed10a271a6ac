"""``python -m agent CONFIG --id I``: one robot as a Zenoh process (SPEC §6, lockstep mode)."""

import os
import sys

from etswarm import stopping

stopping.install(sigterm_exit=143)  # first: a stop during the imports below is kept for later
try:
    from agent.robot import main

    code = main()
except KeyboardInterrupt:  # Ctrl-C while still starting (later ones are handled inside main)
    print("agent: interrupted while starting", file=sys.stderr, flush=True)
    os._exit(130)  # now: a half-done import must not turn the exit into a re-raised SIGINT
sys.exit(code)
