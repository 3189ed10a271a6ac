"""``python -m agent CONFIG --id I``: one robot as a Zenoh process (docs/guide/launch.md, lockstep mode)."""

from etswarm.runtime import stopping


def _main():
    from agent.robot import main

    return main


stopping.run_main(_main, "agent", sigterm_exit=143)
