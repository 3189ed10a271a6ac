"""The Pillow renderer of pareto.png: ticks, the data-to-pixel map, and a figure read back from its file."""

import numpy as np
import pytest
from PIL import Image

from etswarm import quickplot as qp
from etswarm import sweep


def test_linear_ticks_are_round_steps_inside_the_range():
    assert qp.nice_ticks(0.0, 1.0) == [0.0, 0.2, 0.4, 0.6, 0.8, 1.0]
    assert qp.nice_ticks(0.13, 0.87) == [0.2, 0.4, 0.6, 0.8]
    assert qp.nice_ticks(-3.0, 12.0) == [0.0, 5.0, 10.0]  # 15/6 = 2.5 -> steps of 5


def test_log_ticks_are_decades_or_1_2_5_inside_one():
    assert qp.nice_ticks(0.013, 42.0, log=True) == [0.1, 1.0, 10.0]
    assert qp.nice_ticks(1.5, 8.0, log=True) == [2.0, 5.0]


def test_tick_labels():
    assert [qp.tick_label(v) for v in (0.0, 0.2, 3.0, 1e-5, 2e5)] == ["0", "0.2", "3", "1e-5", "2e5"]


def test_axes_map_corners_and_decades():
    ax = qp.Axes((100, 50, 500, 450), (0.0, 1.0), (0.01, 100.0), ylog=True)
    assert ax.px(0.0, 0.01) == (100, 450)
    assert ax.px(1.0, 100.0) == (500, 50)
    assert ax.px(0.5, 1.0) == pytest.approx((300, 250))  # 1 is half way between 0.01 and 100 in decades


def _near(img, xy, colour, r=2, tol=40):
    """Whether a pixel within ``r`` of ``xy`` has ``colour`` (each channel within ``tol``)."""
    a = np.asarray(img).astype(int)
    x, y = int(round(xy[0])), int(round(xy[1]))
    patch = a[y - r:y + r + 1, x - r:x + r + 1]
    return bool((np.abs(patch - np.array(colour)).max(axis=-1) <= tol).any())


def test_pareto_png_marks_the_front_and_the_other_points(tmp_path):
    # a hand-made table: the front is (0.1, 3), (0.3, 1), (0.6, 0.5); (0.5, 2) is beaten; (0.2, 4) did not converge
    rows = [{"trigger.sigma": s, "broadcast_ratio": r, "integral_estimation_error": e, "converged": c}
            for s, r, e, c in [(0.1, 0.1, 3.0, True), (0.3, 0.3, 1.0, True), (0.6, 0.6, 0.5, True),
                               (0.5, 0.5, 2.0, True), (0.9, 0.2, 4.0, False)]]
    path = tmp_path / "pareto.png"
    sweep.plot_pareto(path, rows, ["trigger.sigma"], error_key="integral_estimation_error", title="hand-made")
    img = Image.open(path).convert("RGB")
    assert img.size == (880, 600)
    fig = qp.Figure()
    xs, ys = [r["broadcast_ratio"] for r in rows], [r["integral_estimation_error"] for r in rows]
    ax = fig.axes(qp.limits(xs), qp.limits(ys, log=True), ylog=True)  # the map plot_pareto draws with
    for x, y in [(0.1, 3.0), (0.3, 1.0), (0.6, 0.5)]:  # open red circles around the front's points
        cx, cy = ax.px(x, y)
        assert _near(img, (cx + 5, cy), qp.RED, r=1) or _near(img, (cx - 5, cy), qp.RED, r=1)
    assert _near(img, ax.px(0.5, 2.0), qp.faded(qp.BLUE))  # a converged point off the front: a blue dot
    assert not _near(img, ax.px(0.5, 2.0), qp.RED, r=6)
    assert _near(img, ax.px(0.2, 4.0), qp.faded(qp.GRAY))  # the one that did not converge: a grey cross
    # text is drawn: the title row and the x label row hold dark pixels, the plot is not blank
    a = np.asarray(img).astype(int)
    assert (a[15:35].min(axis=-1) < 100).any() and (a[570:590].min(axis=-1) < 100).any()
    assert a.std() > 10


def test_pareto_png_of_a_sweep_with_a_diverged_point(tmp_path):
    """A point whose error is NaN (a run that diverged) is on no axis: it is left out, label and all."""
    rows = [{"trigger.sigma": s, "broadcast_ratio": r, "integral_estimation_error": e, "converged": c}
            for s, r, e, c in [(0.1, 0.1, 3.0, True), (0.3, 0.3, 1.0, True), (0.7, 0.05, float("nan"), False)]]
    path = tmp_path / "pareto.png"
    sweep.plot_pareto(path, rows, ["trigger.sigma"], error_key="integral_estimation_error", title="diverged")
    img = Image.open(path).convert("RGB")
    assert img.size == (880, 600) and np.asarray(img).std() > 10
