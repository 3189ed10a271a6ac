"""``python -m agent CONFIG --id I``: one robot as a Zenoh process (SPEC §6, lockstep mode)."""

import sys

from agent.robot import main

sys.exit(main())
