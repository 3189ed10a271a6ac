"""A batch run's figures and recording, written by a detached process after its data (``python -m etswarm.app.background``).

``etswarm simulate`` writes the data (config, time series, events, summary) and prints its headline; the
figures and ``recording.rrd`` take longer than the run itself, so by default they are made by a process of
their own that outlives the command: the run folder holds the file :data:`PENDING` until that process is done,
and ``outputs.log`` only if something in it failed. ``--wait`` (or ``ETSWARM_WAIT=1`` in the environment)
writes them before the command returns instead.

``python -m etswarm.app.background RUN_DIR [--plots] [--format F ...] [--record PATH] [--rerun-every K]``
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path

from etswarm.outputs import runfolder
from etswarm.outputs.runfolder import LOG, PENDING  # (the marker and log of a detached writer)


def wanted_wait(flag: bool) -> bool:
    """Whether the outputs are written before the command returns: ``--wait``, or ``ETSWARM_WAIT`` set to
    anything but ``""``/``0``."""
    return flag or os.environ.get("ETSWARM_WAIT", "") not in ("", "0")


def start(run_dir, *, plots: bool, formats=("png",), record: str | None = None, every: int | None = None,
          view_agent=None) -> int | None:
    """Start the detached process that writes ``run_dir``'s figures (with ``plots``, in ``formats``) and its
    recording (to ``record``, a frame every ``every`` steps); its pid, or None if it could not start (the
    caller then writes them itself)."""
    from etswarm.app import procargs
    from etswarm.runtime import stopping

    out = Path(run_dir)
    cmd = [sys.executable, "-m", "etswarm.app.background"] + arguments(out, plots=plots, formats=formats,
                                                                        record=record, every=every,
                                                                        view_agent=view_agent)
    env = procargs.child_env()
    stopping.single_threaded_maths(env)
    try:
        runfolder.mark_pending(out, plots=plots, recording=record)
        with open(out / LOG, "ab") as log:
            proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=log, stderr=log, env=env,
                                    start_new_session=True)  # (a Ctrl-C at the shell afterwards is not for it)
    except OSError:
        (out / PENDING).unlink(missing_ok=True)
        (out / LOG).unlink(missing_ok=True)
        return None
    return proc.pid


def arguments(run_dir, *, plots: bool, formats=("png",), record: str | None = None, every: int | None = None,
              view_agent=None) -> list[str]:
    """The command line of :func:`main` for what :func:`start` is asked to write."""
    args = [str(run_dir)]
    if plots:
        args += ["--plots", "--format", *formats]
    if record:
        args += ["--record", str(record)] + (["--rerun-every", str(every)] if every else [])
        args += ["--view-agent", str(view_agent)] if view_agent is not None else []
    return args


def later(run_dir, *, say, plots: bool, formats=("png",), record: str | None = None, every: int | None = None,
          view_agent=None) -> None:
    """A run's figures (with ``plots``) and recording (to ``record``) written by the detached process of
    :func:`start`, saying so with ``say(text)``; written here and now if that process cannot start (Ctrl-C may
    then stop them: the data is out)."""
    import signal

    pid = start(run_dir, plots=plots, formats=formats, record=record, every=every, view_agent=view_agent)
    what = " and ".join((["the figures (plots/)"] if plots else [])
                        + ([f"the recording ({Path(record).name})"] if record else []))
    if pid is not None:
        say(f"etswarm: {what} are being written in the background (process {pid}, a few seconds; the run folder "
            f"holds {PENDING} until they are; --wait waits for them)")
        return
    say(f"etswarm: could not start a background process: writing {what} now")
    signal.signal(signal.SIGINT, signal.default_int_handler)
    if main(arguments(run_dir, plots=plots, formats=formats, record=record, every=every,
                      view_agent=view_agent)) != 0:
        say(f"etswarm: see {Path(run_dir) / LOG}")


def pending(run_dir) -> bool:
    """True while ``run_dir``'s background outputs are still being written."""
    return (Path(run_dir) / PENDING).exists()


def wait(run_dir, timeout_s: float = 120.0) -> bool:
    """Wait until ``run_dir``'s background outputs are written; False if they still are not after ``timeout_s``."""
    end = time.monotonic() + timeout_s
    while pending(run_dir):
        if time.monotonic() > end:
            return False
        time.sleep(0.05)
    return True


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m etswarm.app.background")
    p.add_argument("run_dir")
    p.add_argument("--plots", action="store_true")
    p.add_argument("--format", nargs="+", default=["png"])
    p.add_argument("--record", default=None)
    p.add_argument("--rerun-every", type=int, default=None)
    p.add_argument("--view-agent", default=None)
    args = p.parse_args(argv)
    out = Path(args.run_dir)
    failed = []
    try:
        recorder = None
        if args.record:
            from etswarm.app.launch import viewers

            recorder = viewers.record_run(out, save=args.record, every=args.rerun_every, view_agent=args.view_agent)
        if args.plots:
            failed += _draw(out, args.format)
        if recorder is not None and recorder.wait() != 0:
            failed.append(f"the recording {args.record} was not written (exit {recorder.returncode})")
    finally:
        for line in failed:
            print(f"etswarm: {line}", file=sys.stderr, flush=True)
        log = out / LOG
        try:
            if not failed and log.exists() and log.stat().st_size == 0:
                log.unlink()
        except OSError:
            pass
        (out / PENDING).unlink(missing_ok=True)
    return 1 if failed else 0


def _draw(out: Path, formats) -> list[str]:
    from etswarm.errors import EtswarmError
    from etswarm.outputs import plots, runfolder

    try:
        summary, ts = runfolder.load(out)
        if ts["t"].size < 2:
            return []  # (nothing to draw: the run ended before it stepped, its summary says so)
        helper = runfolder.PlotHelper.start(out)
        try:
            plots.draw_all(ts, summary, out / "plots", helper=helper, formats=formats)
        finally:
            if helper is not None:
                helper.close()
    except EtswarmError as exc:
        return [f"the figures were not drawn: {exc}"]
    except Exception as exc:  # noqa: BLE001 - nobody else sees this process fail: say it in the log
        return [f"the figures were not drawn: {type(exc).__name__}: {exc}"]
    return []


if __name__ == "__main__":
    from etswarm.runtime import stopping

    stopping.arm_fast_exit()
    stopping.exit_now(main())
