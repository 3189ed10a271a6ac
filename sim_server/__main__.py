"""``python -m sim_server CONFIG``: the plant server of a distributed run (SPEC §6)."""

import sys

from sim_server.plant import main

sys.exit(main())
