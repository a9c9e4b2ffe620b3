"""Pure terminal rendering for advising: the executed 2-D path and the speed timelines.

Everything here is a function of arrays that returns Rich renderables (``Text``, ``Table``),
so it is unit-tested without a terminal and works over SSH (Unicode braille, no images).

The braille canvas has 2 x 4 dots per character cell; a terminal cell is about twice as tall
as wide, so dots are nearly square and the path keeps its aspect ratio. Each cell takes one
colour: the style of the highest-priority dot drawn into it (later wins on a tie).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from rich.table import Table
from rich.text import Text

__all__ = [
    "SELECTION_STYLE",
    "SPEED_STYLES",
    "BrailleCanvas",
    "PathTransform",
    "actions_table",
    "column_to_index",
    "index_to_column",
    "path_legend",
    "path_transform",
    "path_view",
    "speed_style",
    "timeline",
    "zoom_points",
    "ZOOMS",
]

#: Path colours from slow to fast (|v| relative to the run's fastest point).
SPEED_STYLES: tuple[str, ...] = ("blue", "cyan", "green", "yellow", "red")
#: The selected segment, on the path and the timelines.
SELECTION_STYLE = "bold magenta"
MARKER_STYLE = "bold magenta"
GOAL_STYLE = "bold bright_white"
START_STYLE = "bold bright_green"
FINAL_STYLE = "bold bright_yellow"
AXIS_STYLE = "grey42"

# bit of dot (dx, dy) within a cell, dx in 0..1, dy in 0..3 (top to bottom)
_BITS = ((0x01, 0x02, 0x04, 0x40), (0x08, 0x10, 0x20, 0x80))
_ARROWS = "→↗↑↖←↙↓↘"


def arrow_for(theta_rad: float) -> str:
    """The arrow character closest to a heading (rad, counter-clockwise from +x)."""
    k = int(round((theta_rad % (2 * math.pi)) / (math.pi / 4))) % 8
    return _ARROWS[k]


class BrailleCanvas:
    """A ``width`` x ``height`` cell canvas of braille dots (``2*width`` x ``4*height``).

    Dot coordinates: x to the right, y downwards, (0, 0) the top-left dot. Dots outside the
    canvas are ignored. ``glyph`` puts a plain character into a cell (over any dots).
    """

    def __init__(self, width: int, height: int) -> None:
        self.width, self.height = max(1, int(width)), max(1, int(height))
        self._bits = np.zeros((self.height, self.width), dtype=np.uint16)
        self._style: list[list[str | None]] = [[None] * self.width for _ in range(self.height)]
        self._prio = np.full((self.height, self.width), -1, dtype=np.int16)
        self._glyphs: dict[tuple[int, int], tuple[str, str]] = {}
        self._glyph_prio: dict[tuple[int, int], int] = {}

    @property
    def dot_width(self) -> int:
        return 2 * self.width

    @property
    def dot_height(self) -> int:
        return 4 * self.height

    def _paint(self, row: int, col: int, style: str | None, priority: int) -> None:
        if style is not None and priority >= self._prio[row, col]:
            self._style[row][col] = style
            self._prio[row, col] = priority

    def dot(self, x: float, y: float, style: str | None = None, priority: int = 0) -> None:
        """Set the dot nearest (x, y)."""
        xi, yi = int(round(x)), int(round(y))
        if not (0 <= xi < self.dot_width and 0 <= yi < self.dot_height):
            return
        row, col = yi // 4, xi // 2
        self._bits[row, col] |= _BITS[xi % 2][yi % 4]
        self._paint(row, col, style, priority)

    def line(self, x0: float, y0: float, x1: float, y1: float, style: str | None = None,
             priority: int = 0) -> None:
        """A straight line of dots from (x0, y0) to (x1, y1), both ends included."""
        steps = int(max(abs(x1 - x0), abs(y1 - y0))) + 1
        for k in range(steps + 1):
            f = k / steps
            self.dot(x0 + f * (x1 - x0), y0 + f * (y1 - y0), style, priority)

    def glyph(self, x: float, y: float, char: str, style: str = "", *, priority: int = 0,
              clamp: bool = True, displace: bool = False) -> bool:
        """Put ``char`` into the cell containing dot (x, y); returns whether it was placed.

        ``clamp``: a point off the canvas goes to the nearest edge cell (else it is not
        drawn). A cell holds one glyph: a lower ``priority`` never replaces a higher one;
        with ``displace`` a glyph whose cell is taken goes to the nearest free neighbouring
        cell instead (so a selection marker never hides S, F or G)."""
        col, row = int(round(x)) // 2, int(round(y)) // 4
        if clamp:
            col = min(max(col, 0), self.width - 1)
            row = min(max(row, 0), self.height - 1)
        elif not (0 <= col < self.width and 0 <= row < self.height):
            return False
        cell = self._free_cell(row, col, priority) if displace else (row, col)
        if cell is None:
            return False
        held = self._glyph_prio.get(cell)
        if held is not None and held > priority:
            return False
        self._glyphs[cell] = (char[:1], style)
        self._glyph_prio[cell] = priority
        return True

    def _free_cell(self, row: int, col: int, priority: int) -> tuple[int, int] | None:
        """(row, col) if no glyph of equal or higher priority holds it, else the nearest
        neighbour that is free (left and right first: text rows are read sideways)."""
        for dr, dc in ((0, 0), (0, -1), (0, 1), (-1, 0), (1, 0), (-1, -1), (-1, 1), (1, -1),
                       (1, 1), (0, -2), (0, 2)):
            r, c = row + dr, col + dc
            if 0 <= r < self.height and 0 <= c < self.width:
                held = self._glyph_prio.get((r, c))
                if held is None or held < priority:
                    return (r, c)
        return None

    def rows(self) -> list[str]:
        """The canvas as plain strings (no styles), one per cell row."""
        out = []
        for r in range(self.height):
            chars = []
            for c in range(self.width):
                g = self._glyphs.get((r, c))
                bits = int(self._bits[r, c])
                chars.append(g[0] if g else (chr(0x2800 + bits) if bits else " "))
            out.append("".join(chars))
        return out

    def render(self) -> Text:
        """The canvas as styled Rich text (rows joined by newlines)."""
        text = Text(no_wrap=True, overflow="crop")
        for r, line in enumerate(self.rows()):
            if r:
                text.append("\n")
            c = 0
            while c < self.width:  # runs of one style keep the text (and SVGs) small
                g = self._glyphs.get((r, c))
                style = g[1] if g else (self._style[r][c] or "")
                e = c + 1
                while (e < self.width and not self._glyphs.get((r, e))
                       and (self._style[r][e] or "") == style and not g):
                    e += 1
                text.append(line[c:e], style=style)
                c = e
        return text


# ----------------------------------------------------------------------------- the path
@dataclass(frozen=True)
class PathTransform:
    """World (m) to canvas dots: ``x_dot = ox + s*x``, ``y_dot = oy - s*y`` (y up in the world)."""

    scale: float
    ox: float
    oy: float

    def to_dots(self, x: np.ndarray | float,
                y: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
        """World points (m) to dot coordinates, elementwise."""
        return (self.ox + self.scale * np.asarray(x, float),
                self.oy - self.scale * np.asarray(y, float))

    def to_dot(self, x: float, y: float) -> tuple[float, float]:
        """One world point (m) to dot coordinates (:meth:`to_dots` for a single point)."""
        xd, yd = self.to_dots(x, y)
        return float(xd), float(yd)

    def cell_to_world(self, col: int, row: int) -> tuple[float, float]:
        """The world point (m) at the centre of a character cell."""
        xd, yd = 2 * col + 0.5, 4 * row + 1.5
        return (xd - self.ox) / self.scale, (self.oy - yd) / self.scale


def path_transform(points_xy: np.ndarray, width: int, height: int,
                   pad: float = 0.08) -> PathTransform:
    """An equal-scale transform fitting ``points_xy`` (k, 2) m into a width x height cell
    canvas."""
    p = np.asarray(points_xy, dtype=float).reshape(-1, 2)
    lo, hi = p.min(axis=0), p.max(axis=0)
    span = np.maximum(hi - lo, 0.2)
    centre = (lo + hi) / 2.0
    dw, dh = 2 * max(1, width) - 1, 4 * max(1, height) - 1
    scale = min(dw / (span[0] * (1 + 2 * pad)), dh / (span[1] * (1 + 2 * pad)))
    return PathTransform(scale, dw / 2.0 - scale * centre[0], dh / 2.0 + scale * centre[1])


def speed_style(speed: float, max_speed: float) -> str:
    """The path colour for |v| = ``speed`` m/s when the fastest point is ``max_speed``."""
    if max_speed <= 1e-9:
        return SPEED_STYLES[0]
    k = int(min(abs(speed) / max_speed, 1.0) * (len(SPEED_STYLES) - 1) + 0.5)
    return SPEED_STYLES[k]


#: Zoom modes of the path view: the whole run, the selected segment, the goal region.
ZOOMS: tuple[str, ...] = ("run", "selection", "goal")
#: The paper's success bound around the goal (m), drawn as a dotted circle.
SUCCESS_RADIUS_M = 1.0
#: Glyph priorities: the goal, start and final pose win over heading arrows and markers.
_P_GOAL, _P_ENDS, _P_ARROW, _P_MARK = 5, 4, 3, 2


def zoom_points(poses: np.ndarray, goal: Sequence[float] | np.ndarray, mode: str = "run",
                selection: tuple[int, int] | None = None) -> np.ndarray:
    """The world points (k, 2) m the path view fits for a zoom ``mode`` (:data:`ZOOMS`).

    ``run``: every pose and the goal. ``selection``: the selected poses (half-open), at least
    0.5 m across. ``goal``: the goal region, the success circle and the poses within
    max(1.5 m, 1.2 x the final distance) of the goal, where circling near it shows."""
    p = np.asarray(poses, dtype=float).reshape(-1, 3)[:, :2]
    g = np.asarray(goal, dtype=float)[:2]
    if mode == "selection" and selection is not None and len(p):
        s, e = max(0, selection[0]), min(len(p), selection[1])
        if s < e:
            pts = p[s:e]
            c = (pts.min(axis=0) + pts.max(axis=0)) / 2
            return np.vstack([pts, c - 0.25, c + 0.25])
    if mode == "goal":
        d_final = float(np.hypot(*(p[-1] - g))) if len(p) else 0.0
        r = max(1.5, 1.2 * d_final)
        near = p[np.hypot(p[:, 0] - g[0], p[:, 1] - g[1]) <= r] if len(p) else p
        box = np.array([g - SUCCESS_RADIUS_M, g + SUCCESS_RADIUS_M])
        return np.vstack([near, box, g[None, :]])
    return np.vstack([p, g[None, :]]) if len(p) else g[None, :]


def path_view(poses: np.ndarray, speeds_mps: np.ndarray, goal: Sequence[float], width: int,
              height: int, selection: tuple[int, int] | None = None,
              markers: tuple[int, int] | None = None,
              zoom: str = "run") -> tuple[Text, PathTransform]:
    """The executed path on a braille canvas, and the transform used (for mouse picking).

    ``poses`` (n, 3) m, m, rad; ``speeds_mps`` (n,) colours the path (:data:`SPEED_STYLES`);
    ``goal`` (x, y, theta). Drawn: ``S`` the start, ``G`` the goal with a heading line ending in
    an arrow and its 1 m success circle (dotted), ``F`` the final pose with its heading, the
    ``selection`` (start, end) half-open thick in :data:`SELECTION_STYLE` (when it is not the
    whole run), and ``[`` ``]`` at the ``markers`` (start index, end index) -- moved to a
    neighbouring cell rather than over S, F or G. ``zoom`` (:data:`ZOOMS`) chooses what the
    view fits (:func:`zoom_points`); what lies outside is clipped.
    """
    p = np.asarray(poses, dtype=float).reshape(-1, 3)
    v = np.asarray(speeds_mps, dtype=float).reshape(-1)
    g = np.asarray(goal, dtype=float)
    n = p.shape[0]
    canvas = BrailleCanvas(width, height)
    fit = zoom_points(p, g, zoom, selection)
    tf = path_transform(fit, canvas.width, canvas.height)
    arrow_m = 0.12 * max(float(np.ptp(fit[:, 0])), float(np.ptp(fit[:, 1])), 0.5)
    # the success circle, dim, under everything else
    gx, gy = tf.to_dot(g[0], g[1])
    r_dots = SUCCESS_RADIUS_M * tf.scale
    for k in range(max(24, int(2 * math.pi * r_dots / 3))):
        a = 2 * math.pi * k / max(24, int(2 * math.pi * r_dots / 3))
        canvas.dot(gx + r_dots * math.cos(a), gy - r_dots * math.sin(a), AXIS_STYLE, 0)
    if n:
        xd, yd = tf.to_dots(p[:, 0], p[:, 1])
        vmax = float(np.max(np.abs(v))) if v.size else 0.0
        sel = selection if selection is not None and selection[0] < selection[1] else None
        if sel is not None and sel[0] <= 0 and sel[1] >= n:
            sel = None  # the whole run selected: nothing to single out, keep the speed colours
        for k in range(n):
            inside = sel is not None and sel[0] <= k < sel[1]
            style = SELECTION_STYLE if inside else speed_style(v[k] if k < v.size else 0.0, vmax)
            prio = 2 if inside else 1
            x1, y1 = (xd[k + 1], yd[k + 1]) if k + 1 < n else (xd[k], yd[k])
            canvas.line(xd[k], yd[k], x1, y1, style, prio)
            if inside:  # thick: visible without colour too (SVGs, monochrome terminals)
                canvas.line(xd[k] + 1, yd[k], x1 + 1, y1, style, prio)
                canvas.line(xd[k], yd[k] + 1, x1, y1 + 1, style, prio)
    # goal with heading
    hx, hy = tf.to_dot(g[0] + arrow_m * math.cos(g[2]), g[1] + arrow_m * math.sin(g[2]))
    canvas.line(gx, gy, hx, hy, GOAL_STYLE, 3)
    canvas.glyph(gx, gy, "G", GOAL_STYLE, priority=_P_GOAL, clamp=False)
    if n:
        fx, fy = tf.to_dot(p[-1, 0], p[-1, 1])
        sx, sy = tf.to_dot(p[0, 0], p[0, 1])
        canvas.glyph(sx, sy, "S", START_STYLE, priority=_P_ENDS, clamp=False, displace=True)
        canvas.glyph(fx, fy, "F", FINAL_STYLE, priority=_P_ENDS, clamp=False, displace=True)
        tx, ty = tf.to_dot(p[-1, 0] + 0.6 * arrow_m * math.cos(p[-1, 2]),
                           p[-1, 1] + 0.6 * arrow_m * math.sin(p[-1, 2]))
        canvas.line(fx, fy, tx, ty, FINAL_STYLE, 3)
        canvas.glyph(tx, ty, arrow_for(p[-1, 2]), FINAL_STYLE, priority=_P_ARROW, clamp=False)
        if markers is not None:
            for idx, ch in ((markers[0], "["), (min(markers[1], n) - 1, "]")):
                if 0 <= idx < n:
                    mx, my = tf.to_dot(p[idx, 0], p[idx, 1])
                    canvas.glyph(mx, my, ch, MARKER_STYLE, priority=_P_MARK, clamp=False,
                                 displace=True)
    canvas.glyph(hx, hy, arrow_for(g[2]), GOAL_STYLE, priority=_P_ARROW, clamp=False)
    return canvas.render(), tf


def path_legend(max_speed_mps: float) -> Text:
    """One line explaining the path view's symbols and colours."""
    t = Text(no_wrap=True, overflow="ellipsis")
    t.append("S", START_STYLE).append(" start  ")
    t.append("G→", GOAL_STYLE).append(" goal  ")
    t.append("F", FINAL_STYLE).append(" final  ")
    t.append("[ ]", MARKER_STYLE).append(" selection  ")
    for s in SPEED_STYLES:
        t.append("█", s)
    t.append(f" 0..{max_speed_mps:.2f} m/s")
    return t


def nearest_index(poses: np.ndarray, x_m: float, y_m: float) -> int:
    """The index of the pose nearest (x_m, y_m)."""
    p = np.asarray(poses, dtype=float).reshape(-1, 3)
    return int(np.argmin((p[:, 0] - x_m) ** 2 + (p[:, 1] - y_m) ** 2))


# ----------------------------------------------------------------------------- timelines
def index_to_column(boundary: int, n_points: int, width: int) -> int:
    """The cell column of a marker at ``boundary`` (0..n_points) on a ``width``-cell timeline."""
    if n_points <= 0:
        return 0
    return min(max(int(boundary * width // n_points), 0), max(width - 1, 0))


def column_to_index(col: int, n_points: int, width: int) -> int:
    """The marker position (0..n_points) for a click on cell column ``col`` of a timeline:
    the first point drawn in that column."""
    if width <= 0:
        return 0
    return min(max(int(math.ceil(col * n_points / width)), 0), n_points)


def timeline(values: np.ndarray, width: int, height: int = 3, *, label: str = "",
             unit: str = "", selection: tuple[int, int] | None = None,
             markers: tuple[int, int] | None = None, active: int = 0) -> Text:
    """A braille line chart of ``values`` (n,) over its index, ``height`` cell rows high.

    Line 1: ``label``, the range and unit. Then the chart (zero line dimmed, the selected
    points in :data:`SELECTION_STYLE`). Last line: ``[`` / ``]`` under the start / end
    ``markers`` (the ``active`` one, 0 or 1, underlined). Column c shows the points
    ``ceil(c*n/width) .. ceil((c+1)*n/width)-1`` (see :func:`column_to_index`).
    """
    y = np.asarray(values, dtype=float).reshape(-1)
    n = y.size
    width, height = max(1, int(width)), max(1, int(height))
    lo = min(0.0, float(y.min())) if n else 0.0
    hi = max(0.0, float(y.max())) if n else 1.0
    if hi - lo < 1e-9:
        hi = lo + 1.0
    head = Text(no_wrap=True, overflow="ellipsis")
    head.append(label, "bold").append(f"  {lo:+.2f}..{hi:+.2f} {unit}", "dim")
    head.truncate(width, overflow="ellipsis")  # one line whatever the renderer does
    canvas = BrailleCanvas(width, height)
    dh = canvas.dot_height - 1

    def ydot(val: float) -> float:
        return dh - (val - lo) / (hi - lo) * dh

    zero = ydot(0.0)
    for xd in range(canvas.dot_width):
        canvas.dot(xd, zero, AXIS_STYLE, 0)
    sel = selection if selection is not None and selection[0] < selection[1] else None
    prev: float | None = None
    for xd in range(canvas.dot_width):
        i0 = int(math.ceil(xd * n / canvas.dot_width))
        i1 = max(i0 + 1, int(math.ceil((xd + 1) * n / canvas.dot_width)))
        if n == 0:
            break
        i0 = min(i0, n - 1)
        val = float(np.mean(y[i0:min(i1, n)]))
        inside = sel is not None and sel[0] < min(i1, n) and i0 < sel[1]
        style, prio = (SELECTION_STYLE, 2) if inside else ("bright_cyan", 1)
        yv = ydot(val)
        canvas.line(xd, prev if prev is not None else yv, xd, yv, style, prio)
        prev = yv
    body = canvas.render()
    cells: list[tuple[str, str]] = [(" ", "")] * width
    if markers is not None and n:
        for which, (b, ch) in enumerate(((markers[0], "["), (markers[1], "]"))):
            col = index_to_column(b if which == 0 else max(b - 1, 0), n, width)
            cells[col] = (ch, MARKER_STYLE + (" reverse" if which == active else ""))
    foot = Text(no_wrap=True, overflow="crop")
    for ch, style in cells:
        foot.append(ch, style)
    return Text("\n", no_wrap=True).join([head, body, foot])


# ----------------------------------------------------------------------------- preview table
def _pair(a: float, b: float) -> Text:
    changed = not np.isclose(a, b)
    t = Text(f"{a:+.2f}", "" if changed else "dim")
    t.append("→", "dim").append(f"{b:+.2f}", "bold magenta" if changed else "dim")
    return t


def actions_table(source_idx: np.ndarray, times_s: np.ndarray, before: np.ndarray,
                  after: np.ndarray, policy_now: np.ndarray | None, policy_after: np.ndarray | None,
                  max_rows: int = 10) -> Table:
    """Per point ``idx``: v and w executed→advised, and the policy there now→re-derived.

    Changed values are highlighted. Long segments show their first and last ``max_rows // 2``
    points around an ellipsis row.
    """
    table = Table(box=None, pad_edge=False, show_edge=False, header_style="bold", expand=False,
                  padding=(0, 1))
    for name in ("idx", "v advised", "v policy", "w advised", "w policy"):
        table.add_column(name, justify="right", no_wrap=True)
    n = len(source_idx)
    half = max(1, max_rows // 2)
    rows = list(range(n)) if n <= max_rows else list(range(half)) + [-1] + list(range(n - half, n))

    def pol(k: int, c: int) -> Text | str:
        if policy_now is None or policy_after is None:
            return "-"
        return _pair(float(policy_now[k, c]), float(policy_after[k, c]))

    for k in rows:
        if k < 0:
            table.add_row("…", "", "", "", "")
            continue
        table.add_row(str(int(source_idx[k])),
                      _pair(float(before[k, 0]), float(after[k, 0])), pol(k, 0),
                      _pair(float(before[k, 1]), float(after[k, 1])), pol(k, 1))
    return table
