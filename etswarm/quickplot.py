"""A small scatter-plot renderer on Pillow, for a figure whose command is over before matplotlib loads.

The sweep's ``pareto.png`` is drawn here: importing matplotlib and laying out
one figure takes ~0.8 s of CPU, more than the 256 runs of a sweep; Pillow
(which matplotlib itself depends on) draws the same figure in ~30 ms. It
knows only what that figure needs: a linear x axis, a linear or log y axis,
ticks and grid, dots, crosses, a line with open circles, labels, a title and a
legend. Pure drawing: the caller decides what to plot.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from importlib.util import find_spec
from pathlib import Path

from PIL import Image, ImageDraw, ImageFont

BLUE, GRAY, RED, BLACK = (31, 119, 180), (127, 127, 127), (214, 39, 40), (0, 0, 0)
GRID = (225, 225, 225)


def _font_file() -> str | None:
    """matplotlib's DejaVu Sans, found without importing matplotlib (it has ∫, ‖, ×, combining marks)."""
    spec = find_spec("matplotlib")
    if spec is None or not spec.submodule_search_locations:
        return None
    path = Path(list(spec.submodule_search_locations)[0]) / "mpl-data" / "fonts" / "ttf" / "DejaVuSans.ttf"
    return str(path) if path.exists() else None


def faded(rgb, alpha=0.6):
    """A colour at ``alpha`` over white (overlapping points stay readable, as with matplotlib's alpha)."""
    return tuple(int(round(alpha * c + (1 - alpha) * 255)) for c in rgb)


def font(size: int):
    f = _font_file()
    return ImageFont.truetype(f, size) if f else ImageFont.load_default(size=size)


def nice_ticks(lo: float, hi: float, *, log: bool = False, target: int = 6) -> list[float]:
    """Tick values inside [lo, hi]: steps of 1, 2 or 5 × 10^k (linear), or decades (log; 1-2-5 within one)."""
    if not (math.isfinite(lo) and math.isfinite(hi)) or hi <= lo:
        return [lo]
    if log:
        a, b = math.floor(math.log10(lo)), math.ceil(math.log10(hi))
        decades = [10.0 ** e for e in range(a, b + 1)]
        ticks = [t for t in decades if lo <= t * (1 + 1e-12) and t <= hi * (1 + 1e-12)]
        if len(ticks) >= 2:
            step = max(1, math.ceil(len(ticks) / target))
            return ticks[::step]
        ticks = [m * d for d in decades for m in (1, 2, 5) if lo <= m * d <= hi]
        return ticks if len(ticks) >= 2 else nice_ticks(lo, hi, target=target)
    raw = (hi - lo) / target
    mag = 10.0 ** math.floor(math.log10(raw))
    step = next(m * mag for m in (1, 2, 5, 10) if m * mag >= raw)
    first = math.ceil(lo / step - 1e-9)
    ticks, i = [], first
    while i * step <= hi + 1e-9 * step:
        ticks.append(round(i * step, 12))
        i += 1
    return ticks


def tick_label(v: float) -> str:
    if v == 0:
        return "0"
    if abs(v) >= 1e4 or abs(v) < 1e-3:
        mant, exp = f"{v:.0e}".split("e")
        return f"{mant}e{int(exp)}"
    return f"{v:.6g}"


@dataclass
class Axes:
    """The data-to-pixel map of one plot area."""

    box: tuple[int, int, int, int]  # left, top, right, bottom [px]
    xlim: tuple[float, float]
    ylim: tuple[float, float]
    ylog: bool = False

    def _frac_y(self, y):
        lo, hi = self.ylim
        if self.ylog:
            return (math.log10(y) - math.log10(lo)) / (math.log10(hi) - math.log10(lo))
        return (y - lo) / (hi - lo)

    def px(self, x: float, y: float) -> tuple[float, float]:
        left, top, right, bottom = self.box
        fx = (x - self.xlim[0]) / (self.xlim[1] - self.xlim[0])
        return left + fx * (right - left), bottom - self._frac_y(y) * (bottom - top)


def limits(values, *, log: bool = False, pad: float = 0.05) -> tuple[float, float]:
    """Axis limits around the finite ``values`` with a margin (a fraction of the span, of decades on log)."""
    vals = [v for v in values if math.isfinite(v) and (v > 0 or not log)]
    if not vals:
        return (0.1, 1.0) if log else (0.0, 1.0)
    lo, hi = min(vals), max(vals)
    if log:
        a, b = math.log10(lo), math.log10(hi)
        span = (b - a) or 1.0
        return 10 ** (a - pad * span), 10 ** (b + pad * span)
    span = (hi - lo) or (abs(hi) or 1.0)
    return lo - pad * span, hi + pad * span


@dataclass
class Figure:
    """A white canvas with one plot area; draw, then :meth:`save`."""

    width: int = 880
    height: int = 600
    margins: tuple[int, int, int, int] = (90, 50, 30, 70)  # left, top, right, bottom [px]
    img: Image.Image = field(init=False)
    draw: ImageDraw.ImageDraw = field(init=False)

    def __post_init__(self):
        self.img = Image.new("RGB", (self.width, self.height), "white")
        self.draw = ImageDraw.Draw(self.img)
        self.small, self.normal = font(11), font(13)
        self.labels = []  # boxes of the point labels drawn so far

    def axes(self, xlim, ylim, *, ylog=False) -> Axes:
        left, top, right, bottom = self.margins
        return Axes((left, top, self.width - right, self.height - bottom), tuple(xlim), tuple(ylim), ylog)

    def frame(self, ax: Axes, *, xlabel: str, ylabel: str, title: str) -> None:
        """Grid, ticks with their labels, the axis box, axis labels and the title."""
        d, (left, top, right, bottom) = self.draw, ax.box
        for t in nice_ticks(*ax.xlim):
            x, _ = ax.px(t, ax.ylim[0])
            d.line([(x, top), (x, bottom)], fill=GRID)
            d.line([(x, bottom), (x, bottom + 5)], fill=BLACK)
            d.text((x, bottom + 8), tick_label(t), font=self.small, fill=BLACK, anchor="mt")
        for t in nice_ticks(*ax.ylim, log=ax.ylog):
            _, y = ax.px(ax.xlim[0], t)
            d.line([(left, y), (right, y)], fill=GRID)
            d.line([(left - 5, y), (left, y)], fill=BLACK)
            d.text((left - 8, y), tick_label(t), font=self.small, fill=BLACK, anchor="rm")
        d.rectangle([left, top, right, bottom], outline=BLACK)
        d.text(((left + right) / 2, self.height - 22), xlabel, font=self.normal, fill=BLACK, anchor="mm")
        d.text((self.width / 2, top / 2), title, font=self.normal, fill=BLACK, anchor="mm")
        # the y label, turned a quarter left
        w = int(d.textlength(ylabel, font=self.normal)) + 8
        label = Image.new("RGB", (w, 22), "white")
        ImageDraw.Draw(label).text((w / 2, 11), ylabel, font=self.normal, fill=BLACK, anchor="mm")
        label = label.rotate(90, expand=True)
        self.img.paste(label, (12, int((top + bottom) / 2 - label.height / 2)))

    @staticmethod
    def _points(ax: Axes, xs, ys, *, clip: bool):
        """Pixel positions of the points the axes can show (finite; positive on a log axis), optionally only
        those inside the plot area."""
        left, top, right, bottom = ax.box
        for x, y in zip(xs, ys):
            if math.isfinite(x) and math.isfinite(y) and (y > 0 or not ax.ylog):
                px, py = ax.px(x, y)
                if not clip or (left <= px <= right and top <= py <= bottom):
                    yield px, py

    # the three markers, shared by the plot and its legend
    def _dot(self, px, py, colour, r=3.0):
        self.draw.ellipse([px - r, py - r, px + r, py + r], fill=colour)

    def _cross(self, px, py, colour, r=3.5):
        self.draw.line([(px - r, py - r), (px + r, py + r)], fill=colour, width=2)
        self.draw.line([(px - r, py + r), (px + r, py - r)], fill=colour, width=2)

    def _circle(self, px, py, colour, r=5.0):
        self.draw.ellipse([px - r, py - r, px + r, py + r], outline=colour, width=2)

    def dots(self, ax: Axes, xs, ys, colour) -> None:
        for p in self._points(ax, xs, ys, clip=True):
            self._dot(*p, colour)

    def crosses(self, ax: Axes, xs, ys, colour) -> None:
        for p in self._points(ax, xs, ys, clip=True):
            self._cross(*p, colour)

    def line_with_circles(self, ax: Axes, xs, ys, colour) -> None:
        pts = list(self._points(ax, xs, ys, clip=False))
        if len(pts) > 1:
            self.draw.line(pts, fill=colour, width=2)
        for p in pts:
            self._circle(*p, colour)

    def annotate(self, ax: Axes, x: float, y: float, text: str, colour) -> bool:
        """Label the point (x, y) above its right, or its left near the right edge; a label that would
        cover an earlier one is left out (returns False), as is the label of a point the axes cannot show."""
        pts = list(self._points(ax, [x], [y], clip=False))
        if not pts:
            return False
        px, py = pts[0]
        w = self.draw.textlength(text, font=self.small)
        right = px + 6 + w > self.width - 4
        at, anchor = ((px - 6, py - 6), "rb") if right else ((px + 6, py - 6), "lb")
        box = self.draw.textbbox(at, text, font=self.small, anchor=anchor)
        if any(box[0] < b[2] and b[0] < box[2] and box[1] < b[3] and b[1] < box[3] for b in self.labels):
            return False
        self.labels.append(box)
        self.draw.text(at, text, font=self.small, fill=colour, anchor=anchor)
        return True

    def legend(self, ax: Axes, entries: list[tuple[str, str, tuple]]) -> None:
        """``entries``: (label, "dot" | "cross" | "line", colour), in a box at the plot's upper right."""
        d, (_, top, right, _) = self.draw, ax.box
        w = max(int(d.textlength(lab, font=self.small)) for lab, _, _ in entries) + 44
        h = 18 * len(entries) + 8
        x0, y0 = right - w - 8, top + 8
        d.rectangle([x0, y0, x0 + w, y0 + h], fill="white", outline=GRID)
        for n, (lab, kind, colour) in enumerate(entries):
            cy, cx = y0 + 13 + 18 * n, x0 + 16
            if kind == "dot":
                self._dot(cx, cy, colour)
            elif kind == "cross":
                self._cross(cx, cy, colour)
            else:
                d.line([(cx - 11, cy), (cx + 11, cy)], fill=colour, width=2)
                self._circle(cx, cy, colour)
            d.text((x0 + 34, cy), lab, font=self.small, fill=BLACK, anchor="lm")

    def save(self, path) -> None:
        self.img.save(path, optimize=False)
