"""A small, fast line plot for the terminal: series drawn with braille dots (2 x 4 per cell).

Plotext rebuilds its whole figure in Python on every redraw (about 5-15 ms per plot here); this
widget only rasterises the segments it is given, so five live plots at 10 Hz stay cheap.
"""

from __future__ import annotations

import math

from rich.segment import Segment
from rich.style import Style
from textual.strip import Strip
from textual.widget import Widget

BRAILLE = 0x2800
#: dot bit of (column 0..1, row 0..3) inside a braille cell
DOT = ((0x01, 0x02, 0x04, 0x40), (0x08, 0x10, 0x20, 0x80))
COLORS = ("cyan", "magenta", "yellow", "green", "red", "blue", "white")
LABEL_WIDTH = 9


def axis_label(value: float, span: float) -> str:
    """``value`` as a y-axis label of at most LABEL_WIDTH - 1 characters, rounded to the axis'
    resolution (4 significant digits of its ``span``) so that a mid-point such as -3.6e-06 on a
    +-1 axis reads 0; shortened by dropping digits, never by cutting the text."""
    if span > 0 and math.isfinite(span):
        value = round(value, 3 - math.floor(math.log10(span)))
    value += 0.0  # -0.0 -> 0.0
    candidates = [f"{value:.0f}"] if abs(value) >= 1e3 else []
    candidates += [f"{value:.{digits}g}" for digits in (3, 2, 1)]
    return next((text for text in candidates if len(text) < LABEL_WIDTH), candidates[-1])


def axis_line(x0: float, x1: float, cols: int) -> str:
    """The x axis under a canvas of ``cols`` cells: the first time at the left, the last (with its
    unit) at the right; the first is left out where both would not fit apart."""
    left, right = f"{x0:.1f}", f"{x1:.1f} s"
    if len(left) + 1 + len(right) > cols:
        return right[:cols].rjust(cols)
    return left + right.rjust(cols - len(left))


def crop(text: str, width: int) -> str:
    """``text`` cut to ``width`` cells with an ellipsis where it was cut."""
    return text if len(text) <= width else text[: max(width - 1, 0)] + "…"


class LinePlot(Widget):
    """``show(title, series, x_range)`` with series = [(xs, ys, label, style)]; style None: next colour.

    Uses textual's line API: the rows are rasterised once per :meth:`show` into cached strips.
    """

    DEFAULT_CSS = "LinePlot { width: 1fr; height: 1fr; }"

    def __init__(self, *, id: str | None = None):  # noqa: A002 - textual's name
        super().__init__(id=id)
        self.title = ""
        self.series: list = []
        self.x_range = (0.0, 1.0)
        self._strips: list[Strip] | None = None
        self._built_for = (0, 0)

    def show(self, title: str, series: list, x_range: tuple[float, float]) -> None:
        self.title, self.series, self.x_range = title, series, x_range
        self._strips = None
        self.refresh()

    def render_line(self, y: int) -> Strip:
        width, height = self.size.width, self.size.height
        if self._strips is None or self._built_for != (width, height):
            base = self.rich_style  # the widget's colours under every segment, and as padding
            self._strips = [Strip(Segment.apply_style(line, base)).crop_extend(0, width, base)
                            for line in self.rasterise(width, height)]
            self._built_for = (width, height)
        return self._strips[y] if y < len(self._strips) else Strip.blank(width, self.rich_style)

    def rasterise(self, width: int, height: int) -> list[list[Segment]]:
        """The plot as lines of segments: title, rows with y labels, x axis, legend."""
        cols, rows = width - LABEL_WIDTH, height - 3  # title, x axis and legend lines
        lines = [[Segment(crop(self.title, width), BOLD)]]
        x0, x1 = self.x_range
        ys = [y for _, values, _, _ in self.series for y in values if math.isfinite(y)]
        if cols < 4 or rows < 2 or not ys or x1 <= x0:
            lines.append([Segment(" (no data yet)", DIM)])
            return lines
        y0, y1 = min(ys), max(ys)
        if y1 - y0 < 1e-9:
            y0, y1 = y0 - 0.5, y1 + 0.5
        pad = 0.05 * (y1 - y0)
        y0, y1 = y0 - pad, y1 + pad
        bits = [[0] * cols for _ in range(rows)]
        owner = [[-1] * cols for _ in range(rows)]
        sx, sy = (2 * cols - 1) / (x1 - x0), (4 * rows - 1) / (y1 - y0)
        for k, (xs, values, _, _) in enumerate(self.series):
            prev = None
            for x, y in zip(xs, values):
                if not (math.isfinite(x) and math.isfinite(y)) or x < x0:
                    prev = None
                    continue
                px, py = (x - x0) * sx, (y1 - y) * sy
                if prev is not None:  # fill the segment so steep lines stay connected
                    steps = int(max(abs(px - prev[0]), abs(py - prev[1])))
                    for j in range(1, steps):
                        f = j / steps
                        _dot(bits, owner, k, prev[0] + f * (px - prev[0]), prev[1] + f * (py - prev[1]), cols, rows)
                _dot(bits, owner, k, px, py, cols, rows)
                prev = (px, py)
        styles = [_style(style or COLORS[k % len(COLORS)]) for k, (_, _, _, style) in enumerate(self.series)]
        span = y1 - y0
        marks = {0: axis_label(y1, span), rows // 2: axis_label(0.5 * (y0 + y1), span),
                 rows - 1: axis_label(y0, span)}
        for r in range(rows):
            line = [Segment(marks.get(r, "").rjust(LABEL_WIDTH - 1) + "|", DIM)]
            row_bits, row_owner = bits[r], owner[r]
            run, run_owner = [], -1  # one segment per run of cells of the same series
            for c in range(cols):
                b = row_bits[c]
                k = row_owner[c] if b else -1
                if k != run_owner and run:
                    line.append(Segment("".join(run), styles[run_owner] if run_owner >= 0 else None))
                    run = []
                run_owner = k
                run.append(chr(BRAILLE + b) if b else " ")
            if run:
                line.append(Segment("".join(run), styles[run_owner] if run_owner >= 0 else None))
            lines.append(line)
        lines.append([Segment(" " * LABEL_WIDTH + axis_line(x0, x1, cols), DIM)])
        legend = [Segment(f" {label}", styles[k]) for k, (_, _, label, _) in enumerate(self.series) if label]
        # under the canvas where it fits, else moved left
        indent = min(LABEL_WIDTH - 1, width - sum(len(segment.text) for segment in legend))
        lines.append([Segment(" " * max(indent, 0)), *legend])
        return lines


BOLD, DIM = Style(bold=True), Style(dim=True)
_STYLES: dict[str, Style] = {}


def _style(name: str) -> Style:
    if name not in _STYLES:
        _STYLES[name] = Style.parse(name)
    return _STYLES[name]


def _dot(bits, owner, k: int, px: float, py: float, cols: int, rows: int) -> None:
    ix, iy = int(px), int(py)
    c, r = ix >> 1, iy >> 2
    if 0 <= c < cols and 0 <= r < rows:
        bits[r][c] |= DOT[ix & 1][iy & 3]
        owner[r][c] = k
