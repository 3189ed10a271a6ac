"""A run folder's figures drawn by two processes: the writer and a plot helper (etswarm.runfolder.PlotHelper)."""

import pytest

from etswarm import batch, plots, runfolder
from etswarm.analysis import design

from conftest import short_thesis


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    scn = short_thesis(1.0)
    res = batch.BatchEngine(scn, dsg=design(scn)).run()
    out = tmp_path_factory.mktemp("run")
    runfolder.write(res, out, plots=False)
    return out


def _refuse(*_a, **_k):
    raise AssertionError("drawn by the writer, not by the helper")


def test_the_helper_draws_its_share_and_the_figures_equal_those_drawn_alone(run_dir, tmp_path, monkeypatch):
    summary, ts = runfolder.load(run_dir)
    alone = plots.draw_all(ts, summary, tmp_path / "alone")
    # the helper's figures may not be drawn in this process: a fallback would raise here
    figs = plots.figures(ts)
    for name in plots.HELPER_SHARE:
        if name in figs:
            monkeypatch.setitem(plots.FIGURES, name, _refuse)
    helper = runfolder.PlotHelper(run_dir)
    assert str(run_dir) in helper.proc.args  # (it says which run it draws: `ps` shows it, tests find it)
    shared = plots.draw_all(ts, summary, run_dir / "plots", helper=helper)
    assert helper.proc.returncode == 0
    assert [p.name for p in shared] == [p.name for p in alone]
    assert {"time_update.png", "paths.png"} <= {p.name for p in shared}
    for a, b in zip(alone, shared):
        assert a.read_bytes() == b.read_bytes(), a.name  # the same figure, pixel for pixel


def test_a_helper_that_is_gone_leaves_its_figures_to_the_writer(run_dir, tmp_path):
    summary, ts = runfolder.load(run_dir)
    helper = runfolder.PlotHelper(run_dir)
    helper.proc.kill()
    helper.proc.wait()
    out = tmp_path / "plots"
    (out).mkdir()
    (out / "paths.png").write_bytes(b"left from an earlier drawing")
    written = plots.draw_all(ts, summary, out, helper=helper)
    names = {p.name for p in written}
    assert {"time_update.png", "paths.png", "estimation_errors.png"} <= names
    for p in written:
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", p.name


def test_writing_a_run_folder_leaves_no_helper_behind(run_dir, tmp_path, monkeypatch):
    started = []
    real = runfolder.PlotHelper.start

    def start(run_dir):
        h = real(run_dir)
        started.append(h)
        return h

    monkeypatch.setattr(runfolder.PlotHelper, "start", staticmethod(start))
    scn = short_thesis(0.2)
    res = batch.BatchEngine(scn, dsg=design(scn)).run()
    runfolder.write(res, tmp_path / "run")
    assert len(list((tmp_path / "run" / "plots").glob("*.png"))) == 5
    assert started and all(h is None or h.proc.poll() is not None for h in started)
