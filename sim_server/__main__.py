"""``python -m sim_server CONFIG``: the plant server of a distributed run (docs/guide/launch.md)."""

import sys

from etswarm.runtime import stopping


def _main():
    from sim_server.plant import main

    return main


def _forget():
    """The launcher is gone: the run's keys go now (:func:`etswarm.wire.credentials.remove_own`)."""
    from etswarm.app.procargs import arg_value
    from etswarm.wire import credentials

    cred = arg_value(sys.argv, "--credentials")
    if cred:
        credentials.remove_own(cred, whole_run=True)


# the plant writes what it has once its launcher is gone (it leaves at once only while it still imports)
stopping.run_main(_main, "sim_server", note=" (nothing was recorded)", on_orphan=_forget)
