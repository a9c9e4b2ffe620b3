"""Pure rendering: braille canvas, path view, timelines, preview table."""

from __future__ import annotations

import numpy as np
from rich.console import Console

from aopi_hw.advise.plot import (
    SELECTION_STYLE,
    BrailleCanvas,
    actions_table,
    arrow_for,
    column_to_index,
    index_to_column,
    nearest_index,
    path_transform,
    path_view,
    speed_style,
    timeline,
)


def plain(renderable, width=100) -> str:
    c = Console(width=width, record=True, color_system=None)
    c.print(renderable)
    return c.export_text()


def test_braille_dots_and_lines():
    c = BrailleCanvas(2, 1)
    c.dot(0, 0)
    c.dot(1, 3)
    c.dot(99, 99)  # ignored
    assert c.rows() == [chr(0x2800 + 0x01 + 0x80) + " "]
    c = BrailleCanvas(3, 1)
    c.line(0, 0, 5, 0)
    assert c.rows() == [chr(0x2809) * 3]  # top row of dots in each cell
    c.glyph(0, 0, "S")
    assert c.rows()[0][0] == "S"


def test_cell_style_is_the_highest_priority():
    c = BrailleCanvas(1, 1)
    c.dot(0, 0, "red", 1)
    c.dot(1, 1, "blue", 0)
    c.dot(0, 2, SELECTION_STYLE, 2)
    spans = c.render().spans
    assert [s.style for s in spans] == [SELECTION_STYLE]


def test_arrows_and_speed_styles():
    assert arrow_for(0.0) == "→" and arrow_for(np.pi / 2) == "↑" and arrow_for(-np.pi / 2) == "↓"
    assert arrow_for(np.pi) == "←"
    assert speed_style(0.0, 1.0) == "blue" and speed_style(1.0, 1.0) == "red" and speed_style(0.5, 0.0) == "blue"


def test_transform_keeps_aspect_and_round_trips():
    tf = path_transform(np.array([[0.0, 0.0], [2.0, 1.0]]), 40, 10)
    x0, y0 = tf.to_dots(0.0, 0.0)
    x1, y1 = tf.to_dots(2.0, 1.0)
    assert abs((x1 - x0) / (y0 - y1) - 2.0) < 1e-9  # equal scale: dx/dy in dots = 2 m / 1 m
    assert 0 <= min(x0, x1) and max(x0, x1) <= 79 and 0 <= min(y0, y1) and max(y0, y1) <= 39
    wx, wy = tf.cell_to_world(int(x1 // 2), int(y1 // 4))
    assert abs(wx - 2.0) < 0.1 and abs(wy - 1.0) < 0.2


def test_path_view_marks_start_goal_final_and_selection():
    t = np.linspace(0, np.pi / 2, 50)
    poses = np.column_stack([np.sin(t), 1 - np.cos(t), t])
    text, tf = path_view(poses, np.linspace(0, 0.5, 50), (1.5, 1.5, 0.0), 40, 12,
                         selection=(10, 20), markers=(10, 20))
    s = text.plain
    for ch in "SGF[]":
        assert ch in s
    assert "→" in s  # goal heading 0 rad
    assert len(s.split("\n")) == 12 and all(len(r) == 40 for r in s.split("\n"))
    assert any(sp.style == SELECTION_STYLE for sp in text.spans)
    assert nearest_index(poses, *poses[33, :2]) == 33


def test_timeline_geometry_and_markers():
    n, width = 100, 50
    assert index_to_column(0, n, width) == 0 and index_to_column(n, n, width) == width - 1
    assert column_to_index(0, n, width) == 0 and column_to_index(25, n, width) == 50
    assert column_to_index(width, n, width) == n
    for b in range(n + 1):  # a click on a marker's column maps back near it
        assert abs(column_to_index(index_to_column(b, n, width), n, width) - b) <= n / width
    txt = timeline(np.sin(np.linspace(0, 6, n)), width, 3, label="w", unit="rad/s",
                   selection=(20, 40), markers=(20, 40))
    lines = txt.plain.split("\n")
    assert lines[0].startswith("w") and "rad/s" in lines[0]
    assert len(lines) == 5 and lines[-1].index("[") == 10 and lines[-1].index("]") == 19


def test_actions_table_shows_changes_and_elides():
    idx = np.arange(100, 120)
    before = np.column_stack([np.full(20, 0.3), np.full(20, -0.1)])
    after = before * [2.0, 1.0]
    out = plain(actions_table(idx, idx / 30, before, after, before, after, max_rows=6))
    assert "100" in out and "119" in out and "110" not in out and "…" in out
    assert "+0.30→+0.60" in out and "-0.10→-0.10" in out
    assert "-" in plain(actions_table(idx[:2], idx[:2] / 30, before[:2], after[:2], None, None))
