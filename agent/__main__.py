"""``python -m agent CONFIG --id I``: one robot as a Zenoh process (docs/guide/launch.md, lockstep mode)."""

import sys

from etswarm.runtime import stopping

#: An agent whose launcher is gone leaves this long after it is asked to stop, wherever it is [s]: it has
#: nothing of its own to write.
ORPHAN_GRACE_S = 1.0


def _main():
    from agent.robot import main

    return main


def _forget():
    """The launcher is gone: the run's keys go now (:func:`etswarm.wire.credentials.remove_own`)."""
    from etswarm.app.procargs import arg_value
    from etswarm.wire import credentials

    cred = arg_value(sys.argv, "--credentials")
    if cred:
        credentials.remove_own(cred, whole_run=True)


stopping.run_main(_main, "agent", sigterm_exit=143, on_orphan=_forget, hard_after=ORPHAN_GRACE_S)
