"""``python -m sim_server CONFIG``: the plant server of a distributed run (docs/guide/launch.md)."""

from etswarm.runtime import stopping


def _main():
    from sim_server.plant import main

    return main


stopping.run_main(_main, "sim_server", note=" (nothing was recorded)")
