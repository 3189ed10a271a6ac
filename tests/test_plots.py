"""A run folder's figures drawn by two processes: the writer and a plot helper (etswarm.outputs.runfolder.PlotHelper)."""

import pytest

from etswarm.engine import batch
from etswarm.outputs import plots, runfolder
from etswarm.maths.analysis import design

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


# ----------------------------------------------------------------------------- figures ready to print


def _image(path):
    import matplotlib.image as mpimg

    img = mpimg.imread(path)
    assert img.shape[0] > 300 and img[..., :3].std() > 0.02, path  # not blank
    return img


def test_every_figure_is_written_in_every_format_asked_for(tmp_path):
    import subprocess

    from conftest import THESIS
    from test_sweep import ETSWARM

    proc = subprocess.run(ETSWARM.split() + ["simulate", str(THESIS), "--set", "duration=1.0", "--out",
                                             str(tmp_path / "run"), "--quiet", "--no-rerun", "--format", "pdf,svg"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    pngs = sorted((tmp_path / "run" / "plots").glob("*.png"))
    assert len(pngs) == 5
    for png in pngs:
        _image(png)
        pdf, svg = png.with_suffix(".pdf"), png.with_suffix(".svg")
        assert pdf.read_bytes()[:5] == b"%PDF-" and pdf.stat().st_size > 5000
        text = svg.read_text()
        assert "<svg" in text and "</svg>" in text
    # report redraws them in another format set; a format nobody knows is one line
    proc = subprocess.run(ETSWARM.split() + ["report", str(tmp_path / "run"), "--format", "png,tiff"],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "figure formats" in proc.stderr and len(proc.stderr.strip().splitlines()) == 1


def _axes_texts(fig):
    return [t.get_text() for ax in fig.axes for t in ax.get_legend().get_texts()] if fig.axes else []


def test_a_3d_run_is_drawn_in_3d_with_its_projections(tmp_path, monkeypatch):
    import matplotlib.pyplot as plt

    scn = short_thesis(1.0, set={"dims": 3, "robots.initial_positions": "[[0,0,0],[0.5,1.2,0.3],[1,0.5,-0.2],[0.6,0.7,0.5]]",
                                 "tasks.centroid_path.start": "[0,0,0]", "tasks.centroid_path.goal": "[2,2,1]",
                                 "tasks.formation_shape.offsets":
                                     "[[-0.75,-0.75,0],[0.75,-0.75,0],[0.75,0.75,0.5],[-0.75,0.75,0.5]]"})
    res = batch.simulate(scn)
    runfolder.write(res, tmp_path / "run", plots=False)
    summary, ts = runfolder.load(tmp_path / "run")
    seen = {}
    monkeypatch.setattr(plots, "_save", lambda fig, path: seen.setdefault("fig", fig) and path)
    plots.paths(ts, summary, tmp_path / "paths.png")
    fig = seen["fig"]
    kinds = [type(ax).__name__ for ax in fig.axes]
    assert kinds.count("Axes3D") == 1 and len(fig.axes) == 3
    ax3 = next(ax for ax in fig.axes if type(ax).__name__ == "Axes3D")
    # every robot's path is drawn with its z coordinate
    import numpy as np

    z = [ln.get_data_3d()[2] for ln in ax3.get_lines() if ln.get_label().startswith("robot")]
    assert len(z) == 4 and all(np.array_equal(a, ts["x"][:, i, 2]) for i, a in enumerate(z))
    assert np.ptp(ts["x"][:, :, 2]) > 0.5  # (the team does move in z)
    assert {ax.get_ylabel() for ax in fig.axes if type(ax).__name__ != "Axes3D"} == {"y [m]", "z [m]"}
    plt.close(fig)


def test_an_uncontrolled_task_is_drawn_as_such(tmp_path, monkeypatch):
    import matplotlib.pyplot as plt

    res = batch.simulate(short_thesis(1.0, tasks="formation"))
    runfolder.write(res, tmp_path / "run", plots=False)
    summary, ts = runfolder.load(tmp_path / "run")
    seen = []
    monkeypatch.setattr(plots, "_save", lambda fig, path: seen.append(fig) or path)
    plots.tracking_errors(ts, summary, tmp_path / "t.png")
    plots.paths(ts, summary, tmp_path / "p.png")
    tracking, paths_fig = seen
    lines = {ln.get_label(): ln for ln in tracking.axes[0].get_lines()}
    off = next(v for k, v in lines.items() if k.startswith("centroid"))
    assert "not controlled" in off.get_label() and off.get_linestyle() == "--"
    assert all("not controlled" not in k for k in lines if k.startswith("formation"))
    # the desired centroid is no target of this run: not drawn
    assert not any("desired centroid" in ln.get_label() for ln in paths_fig.axes[0].get_lines())
    plt.close("all")


def test_compare_shades_every_fault_and_labels_runs_by_their_config(tmp_path):
    import subprocess

    from conftest import ROOT, THESIS
    from test_sweep import ETSWARM

    for name, cfg in (("base", THESIS), ("cut", ROOT / "config" / "faults-cut.toml")):
        proc = subprocess.run(ETSWARM.split() + ["simulate", str(cfg), "--set", "duration=6.0", "--out",
                                                 str(tmp_path / name), "--quiet", "--no-plots", "--no-rerun"],
                              capture_output=True, text=True, timeout=120)
        assert proc.returncode == 0, proc.stderr
    from etswarm.outputs import compare

    loaded = [(tmp_path / n, *runfolder.load(tmp_path / n)) for n in ("base", "cut")]
    labels = compare.labels([(d, s) for d, s, _ in loaded])
    assert labels == ["thesis", "faults-cut"]
    import matplotlib.pyplot as plt

    seen = []
    orig = plots._save

    def keep(fig, path):
        seen.append([t.get_text() for t in fig.axes[0].get_legend().get_texts()])
        return orig(fig, path)

    plots._save, saved = keep, plots._save
    try:
        written = compare.plot([(lab, s, ts) for (_, s, ts), lab in zip(loaded, labels)], tmp_path / "cmp")
    finally:
        plots._save = saved
    assert len(written) == 3
    for path, legend in zip(written, seen):
        _image(path)
        assert legend[:2] == ["thesis", "faults-cut"] and "cut link 1->2 (faults-cut)" in legend
    plt.close("all")


@pytest.mark.parametrize("dims", [2, 3])
def test_a_crowd_of_robots_is_drawn_without_a_legend_per_robot_or_a_scribbled_polygon(tmp_path, dims):
    """N = 40: one legend entry for the team's paths and its points at a few instants, no polygon through all."""
    import matplotlib.pyplot as plt
    import numpy as np

    rng = np.random.default_rng(0)
    n, k = 40, 50
    x = np.cumsum(rng.normal(scale=0.05, size=(k, n, dims)), axis=0)
    ts = {"t": np.arange(k) * 0.01, "x": x, "desired_centroid": x.mean(axis=1)}
    summary = {"name": "crowd", "trigger": "periodic", "tasks": "both", "n_robots": n}
    seen = {}
    plots._save, save = (lambda fig, path: seen.setdefault("fig", fig) and path), plots._save
    try:
        plots.paths(ts, summary, tmp_path / "paths.png")
    finally:
        plots._save = save
    fig = seen["fig"]
    texts = [t.get_text() for leg in [*fig.legends, *(ax.get_legend() for ax in fig.axes)] if leg
             for t in leg.get_texts()]
    assert f"robots 1..{n} (colour by number)" in texts and not any(t.startswith("robot ") for t in texts)
    assert "the team at a few instants" in texts and "the team as the formation's polygon" not in texts
    grey = [ln for ax in fig.axes for ln in ax.get_lines() if ln.get_color() == "0.35"]
    assert grey == []
    fig.savefig(tmp_path / "crowd.png")
    _image(tmp_path / "crowd.png")
    plt.close(fig)
