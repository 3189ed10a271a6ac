"""``python -m sim_server CONFIG``: the plant server of a distributed run (SPEC §6)."""

import os
import sys

from etswarm import stopping

stopping.install()  # first: a stop during the imports below is kept for later
try:
    from sim_server.plant import main

    code = main()
except KeyboardInterrupt:  # Ctrl-C or the launcher's SIGTERM while still starting: nothing was recorded yet
    print("sim_server: interrupted while starting (nothing was recorded)", file=sys.stderr, flush=True)
    os._exit(130)  # now: a half-done import must not turn the exit into a re-raised SIGINT
sys.exit(code)
