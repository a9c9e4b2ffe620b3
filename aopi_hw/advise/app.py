"""The advising terminal: a Textual view over :mod:`aopi_hw.advise.core` and the dataset.

Screens: the executed path (braille, coloured by speed) beside the translational and
rotational speed timelines with the selection markers; below, the nine operators of the
paper's Fig. 3, the preview (actions before / after and what the re-derived policy would do
there) and the history of advice on this execution; a status line at the bottom.

Keys: ``[`` / ``]`` pick the start / end marker, left/right move it by 1 point, shift+left/
right by 10, page up/down by 100, home/end to the run's ends, ``s`` types a segment
``start:end``; ``0``-``8`` pick an operator (or up/down + enter in its list), ``p`` changes
its parameter (cw/ccw, less/more,
ac/de; a goal ``x,y,theta`` for operator 0); ``c`` commits, ``l`` leaves the execution as is,
``u`` undoes the advice highlighted in the history, ``n`` executes the next practice goal
(only with an executor), ``escape`` stops a running execution, ``z`` zooms the path (the whole
run, the selected segment, the goal region), ``q`` quits. Mouse: a click on a timeline or on
the path moves the active marker there.

The preview re-derives the policy in a worker thread (a busy indicator shows meanwhile);
the title carries the run's end reason, final errors and strict success; while a practice
execution runs, the path view draws the live path. Below :data:`MIN_SIZE` the app says so
instead of drawing empty boxes, and below :data:`COMPACT_BELOW` it uses a compact layout.

The control loop never imports this module; the app reaches the robot only through the
injected ``executor`` (a callable returning the new run's id, run in a worker thread).
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, cast

import numpy as np
from rich.console import Group, RenderableType
from rich.text import Text
from textual import events
from textual.app import App, ComposeResult
from textual.binding import Binding
from textual.containers import Horizontal, Vertical
from textual.message import Message
from textual.screen import ModalScreen
from textual.widget import Widget
from textual.widgets import Footer, Header, Input, Label, OptionList, Static
from textual.widgets.option_list import Option
from textual.worker import Worker, WorkerState

from aopi_hw.advise.core import (
    AdviceError,
    Advising,
    Execution,
    Param,
    Preview,
    PreviewRequest,
    PreviewResult,
    Selection,
    compute_preview,
    parse_param,
)
from aopi_hw.advise.plot import (
    ZOOMS,
    PathTransform,
    actions_table,
    column_to_index,
    nearest_index,
    path_legend,
    path_view,
    timeline,
)
from aopi_hw.errors import AopiError
from aopi_hw.learning.operators import DEFAULT_LIMITS, OPERATORS, OperatorSpec
from aopi_hw.store.dataset import Dataset
from rmp_can.limits import MotionLimits

if TYPE_CHECKING:
    from typing import TypedDict, Unpack

    from textual.timer import Timer

    from aopi_hw.store.records import AdviceRecord, RunInfo, RunPoints

    class WidgetOptions(TypedDict, total=False):
        """The keyword arguments of :class:`textual.widget.Widget` (the views pass them on)."""

        name: str | None
        id: str | None
        classes: str | None
        disabled: bool
        markup: bool

__all__ = ["AdviseApp", "COMPACT_BELOW", "MIN_SIZE"]

log = logging.getLogger(__name__)

#: The smallest terminal (columns, rows) on which every pane shows its content (measured by
#: tests/advise/test_advise_layout.py); below it the app says so instead of drawing boxes.
MIN_SIZE = (91, 26)
#: Below this many columns or rows the compact layout is used (shorter bottom row, the
#: marker line folded into the path's border, narrower side lists).
COMPACT_BELOW = (117, 33)
#: How often the live path of a running practice execution is redrawn (s).
LIVE_REFRESH_S = 0.25

#: Plain-words help for each operator, shown in the preview pane.
OPERATOR_HELP: dict[int, str] = {
    0: "this is where the robot should have been going: recompute the observations towards "
       "another goal (default: where it ended up)",
    1: "drive straight here: rotational speed 0",
    2: "turn here: rotate clockwise (cw) or counter-clockwise (ccw) at half the turn limit",
    3: "turn less jerkily: average the rotational speed over +-5 points",
    4: "turn less / more tightly: rotational speed / or x 1.5 (radius x or / 1.5)",
    5: "turn on the spot here: translational speed 0",
    6: "drive less jerkily: average the translational speed over +-5 points",
    7: "speed up (ac: 1.1x .. 2.0x along the segment) or slow down to a stop (de: 0.9x .. 0x)",
    8: "stop here: both speeds 0",
}


#: Short menu labels (the paper's Fig. 3 wording, shortened to fit a narrow list).
OPERATOR_LABELS: dict[int, str] = {
    0: "reset goal", 1: "no turning", 2: "start turning [cw/ccw]", 3: "smooth rotational speed",
    4: "turn [less/more] tightly", 5: "no translation", 6: "smooth transl. speed",
    7: "transl. [ac/de]celeration", 8: "stop all motion",
}


class PathView(Widget):
    """The executed path; a click moves the active marker to the nearest point."""

    class Picked(Message):
        def __init__(self, index: int) -> None:
            super().__init__()
            self.index = index

    def __init__(self, **kwargs: Unpack[WidgetOptions]) -> None:
        super().__init__(**kwargs)
        self.execution: Execution | None = None
        self.marks: tuple[int, int] = (0, 0)
        self.zoom = ZOOMS[0]
        #: while a practice execution runs: ((n, 4) x, y, theta, v so far, its goal)
        self.live: tuple[np.ndarray, tuple[float, float, float]] | None = None
        self._transform: PathTransform | None = None

    def render(self) -> RenderableType:
        w, h = self.content_size.width, max(1, self.content_size.height - 1)
        if self.live is not None:
            pts, goal = self.live
            v = pts[:, 3] if len(pts) else np.zeros(0)
            text, _ = path_view(pts[:, :3], v, goal, w, h, zoom="run")
            return Group(text, Text(f"live: {len(pts)} ticks, executing (escape stops the robot)",
                                    "bold yellow", no_wrap=True, overflow="ellipsis"))
        ex = self.execution
        if ex is None:
            return Text("no execution loaded", "dim")
        v = ex.points.actions[:, 0]
        text, self._transform = path_view(ex.points.poses, v, ex.info.goal, w, h,
                                          selection=self.marks, markers=self.marks, zoom=self.zoom)
        return Group(text, path_legend(float(np.max(np.abs(v))) if v.size else 0.0))

    def on_click(self, event: events.Click) -> None:
        off = event.get_content_offset(self)
        if (off is None or self.execution is None or self._transform is None
                or self.live is not None):
            return
        x, y = self._transform.cell_to_world(off.x, off.y)
        self.post_message(self.Picked(nearest_index(self.execution.points.poses, x, y)))


class TimelineView(Widget):
    """One speed timeline (``component`` 0: v, 1: w); a click sets the active marker."""

    class Picked(Message):
        def __init__(self, index: int) -> None:
            super().__init__()
            self.index = index

    def __init__(self, component: int, label: str, unit: str,
                 **kwargs: Unpack[WidgetOptions]) -> None:
        super().__init__(**kwargs)
        self.component, self.label, self.unit = component, label, unit
        self.execution: Execution | None = None
        self.marks: tuple[int, int] = (0, 0)
        self.active = 0

    def render(self) -> RenderableType:
        if self.execution is None:
            return Text("")
        h = max(1, self.content_size.height - 2)
        return timeline(self.execution.points.actions[:, self.component],
                        self.content_size.width, h, label=self.label, unit=self.unit,
                        selection=self.marks, markers=self.marks, active=self.active)

    def on_click(self, event: events.Click) -> None:
        off = event.get_content_offset(self)
        if off is None or self.execution is None:
            return
        self.post_message(self.Picked(
            column_to_index(off.x, len(self.execution), self.content_size.width)))


class TextPrompt(ModalScreen[str | None]):
    """A one-line question; dismisses with the text (enter) or None (escape)."""

    BINDINGS = [Binding("escape", "cancel", "cancel")]
    DEFAULT_CSS = """
    TextPrompt { align: center middle; }
    TextPrompt > Vertical { width: 64; height: auto; border: thick $accent; padding: 0 1;
                            background: $surface; }
    """

    def __init__(self, question: str, placeholder: str = "", value: str = "") -> None:
        super().__init__()
        self.question, self.placeholder, self.value = question, placeholder, value

    def compose(self) -> ComposeResult:
        with Vertical():
            yield Label(self.question)
            yield Input(value=self.value, placeholder=self.placeholder, id="prompt")

    def on_input_submitted(self, event: Input.Submitted) -> None:
        self.dismiss(event.value)

    def action_cancel(self) -> None:
        self.dismiss(None)


def run_title(info: RunInfo, points: RunPoints) -> str:
    """The title line of a run: id, kind, goal, size, and how it ended (end reason, final
    errors, strict success)."""
    from aopi_hw.advise.runview import summarize

    sm = summarize(info, points)
    g = info.goal
    errs = ("" if sm.position_error_m is None else
            f" · e_xy {sm.position_error_m:.2f} m, e_θ {sm.heading_error_rad:.2f} rad")
    success = {True: "success", False: "failure", None: "success ?"}[sm.success]
    return (f"run {info.id} ({info.kind}, {info.status}) · goal ({g[0]:.2f}, {g[1]:.2f}, "
            f"{g[2]:.2f}) · {sm.n_points} points, {sm.duration_s:.1f} s · ended "
            f"{sm.end if sm.end is not None else '?'}{errs} · {success}")


def short_advice(rec: AdviceRecord) -> str:
    """A history-list line: ``#3 op 7 ac 10:20``."""
    p = rec.parameter
    if isinstance(p, list):
        p = ",".join(f"{float(v):.1f}" for v in p)
    param = " " + str(p) if p is not None else ""
    return (f"#{rec.id} op {rec.op_number}{param} {rec.seg_start}:{rec.seg_end}"
            + (" undone" if rec.retracted else ""))


class AdviseApp(App[None]):
    """Advise the executions stored in ``dataset_path`` (see the module doc).

    ``run_id``: the execution to show first (default: the latest complete one).
    ``executor``: ``() -> run id`` executing the next practice goal (e.g. a
    :class:`~aopi_hw.advise.practice.PracticeLoop`; its ``stop()`` is called on escape / quit);
    None disables ``n``. ``execute_on_start``: run the executor once when the app starts.
    ``advisor``: recorded with each advice. ``sigma_inv``: the preview's Sigma^-1 (None: tuned).
    """

    TITLE = "aopi advise"
    CSS = """
    #top { height: 1fr; }
    #path { width: 3fr; border: round $primary; padding: 0 1; }
    #right { width: 2fr; }
    TimelineView { height: 1fr; border: round $primary; }
    #marks { height: 4; border: round $primary; padding: 0 1; }
    #bottom { height: 14; }
    #ops { width: 31; }
    #preview { width: 1fr; height: 100%; border: round $secondary; padding: 0 1; }
    #history { width: 26; }
    #status { height: 1; padding: 0 1; background: $panel; }
    #status.error { background: $error 40%; }
    #status.ok { background: $success 30%; }
    #toosmall { display: none; width: 1fr; height: 1fr; content-align: center middle;
                text-align: center; }
    .compact #bottom { height: 11; }
    .compact #marks { display: none; }
    .compact #history { display: none; }
    .compact #path { padding: 0; }
    .too-small #top, .too-small #bottom, .too-small #status { display: none; }
    .too-small #toosmall { display: block; }
    """
    BINDINGS = [
        Binding("left_square_bracket", "pick(0)", "start", priority=True),
        Binding("right_square_bracket", "pick(1)", "end", priority=True),
        Binding("left", "move(-1)", "-1", show=False, priority=True),
        Binding("right", "move(1)", "+1", show=False, priority=True),
        Binding("shift+left", "move(-10)", "-10", show=False, priority=True),
        Binding("shift+right", "move(10)", "+10", show=False, priority=True),
        Binding("pageup", "move(-100)", "-100", show=False, priority=True),
        Binding("pagedown", "move(100)", "+100", show=False, priority=True),
        Binding("home", "jump(0)", "first", show=False, priority=True),
        Binding("end", "jump(1)", "last", show=False, priority=True),
        *[Binding(str(k), f"operator({k})", "op", show=False) for k in range(9)],
        Binding("p", "param", "param"),
        Binding("s", "segment", "segment"),
        Binding("c", "commit", "commit"),
        Binding("l", "leave", "leave as is"),
        Binding("u", "undo", "undo"),
        Binding("n", "next", "next run"),
        Binding("escape", "stop", "stop run", show=False),
        Binding("z", "zoom", "zoom"),
        Binding("q", "quit", "quit"),
    ]

    def __init__(self, dataset_path: str | Path, run_id: int | None = None,
                 executor: Callable[[], int] | None = None, *, advisor: str = "advisor",
                 sigma_inv: Sequence[float] | None = None, execute_on_start: bool = False,
                 limits: MotionLimits = DEFAULT_LIMITS) -> None:
        super().__init__()
        self.dataset_path = Path(dataset_path)
        self.initial_run_id = run_id
        self.executor = executor
        self.execute_on_start = execute_on_start
        self.advisor = advisor
        self.sigma_inv = sigma_inv
        self.limits = limits
        self.dataset: Dataset | None = None
        self.advising: Advising | None = None
        self.execution: Execution | None = None
        self.marks: list[int] = [0, 0]
        self.active = 0
        self.op: OperatorSpec | None = None
        self.param: Param = None
        self.preview: Preview | None = None
        self.message = ""
        self.executing = False
        self._preview_gen = 0          # the newest preview asked for; older results are dropped
        self._announce_op = False      # the next preview states the operator in the status line
        self._live: list[tuple[float, float, float, float]] = []
        self._live_goal: tuple[float, float, float] | None = None
        self._live_timer: Timer | None = None
        if executor is not None and hasattr(executor, "on_tick"):
            executor.on_tick = self._on_live_tick  # called in the executing thread

    # ------------------------------------------------------------------ layout
    def compose(self) -> ComposeResult:
        yield Header(show_clock=False)
        with Horizontal(id="top"):
            yield PathView(id="path")
            with Vertical(id="right"):
                yield TimelineView(0, "v translational", "m/s", id="tl_v")
                yield TimelineView(1, "w rotational", "rad/s", id="tl_w")
                yield Static(id="marks")
        with Horizontal(id="bottom"):
            yield OptionList(*[Option(f"{n} {OPERATOR_LABELS[n]}", id=str(n)) for n in OPERATORS],
                             id="ops")
            yield Static(id="preview")
            yield OptionList(id="history")
        yield Static(id="status")
        yield Static(id="toosmall")
        yield Footer()

    def on_mount(self) -> None:
        self._fit_layout(self.size.width, self.size.height)
        self._path_title()
        self.query_one("#ops").border_title = "operators (0-8)"
        self.query_one("#preview").border_title = "preview"
        self.query_one("#history").border_title = "history (u: undo)"
        self.dataset = Dataset.open(self.dataset_path, create=False)
        self.advising = Advising(self.dataset, advisor=self.advisor, sigma_inv=self.sigma_inv,
                                 limits=self.limits)
        try:
            self.show_run(self.initial_run_id)
        except AopiError as exc:
            self.set_status(str(exc), "error")
        if self.execute_on_start and self.executor is not None:
            self.action_next()

    def on_resize(self, event: events.Resize) -> None:
        self._fit_layout(event.size.width, event.size.height)

    def _fit_layout(self, width: int, height: int) -> None:
        """The compact layout below :data:`COMPACT_BELOW`, a message below :data:`MIN_SIZE`."""
        small = width < MIN_SIZE[0] or height < MIN_SIZE[1]
        self.screen.set_class(small, "too-small")
        self.screen.set_class(width < COMPACT_BELOW[0] or height < COMPACT_BELOW[1], "compact")
        if small:
            self.query_one("#toosmall", Static).update(Text(
                f"the terminal is {width}x{height}: the advising terminal needs at least "
                f"{MIN_SIZE[0]}x{MIN_SIZE[1]} (columns x rows).\nEnlarge the window, or "
                "use scripted advice: aopi advise --op N --segment A:B", "bold"))

    @property
    def too_small(self) -> bool:
        """True while the terminal is below :data:`MIN_SIZE` (the message is shown)."""
        return self.screen.has_class("too-small")

    def _path_title(self) -> None:
        path = self.query_one(PathView)
        path.border_title = f"path · zoom {path.zoom} (z)"
        if self.screen.has_class("compact") and self.execution is not None:
            s, e = self.marks
            path.border_subtitle = Text(f"[ {s} t={self.execution.time_at(s):.2f} s · ] {e} · "
                                        f"{max(0, e - s)} points")  # Text: no markup parsing
        else:
            path.border_subtitle = ""

    def on_unmount(self) -> None:
        self._stop_executor()
        if self.dataset is not None:
            self.dataset.close()

    # ------------------------------------------------------------------ state -> view
    def show_run(self, run_id: int | None) -> None:
        """Load an execution (None: the latest) and reset the selection to the whole run."""
        assert self.advising is not None
        self.execution = self.advising.load(run_id)
        n = len(self.execution)
        self.marks, self.active = [0, n], 0
        self.preview = None
        info = self.execution.info
        self.sub_title = run_title(info, self.execution.points)
        for w in (self.query_one(PathView), *self.query(TimelineView)):
            w.execution = self.execution
        self.refresh_views()
        self.refresh_history()
        self.set_status(f"run {info.id} loaded: [ ] pick a marker, arrows move it, "
                        "0-8 pick an operator")

    def selection(self) -> Selection:
        return Selection(self.marks[0], self.marks[1])

    def set_status(self, message: str, level: str = "info") -> None:
        self.message = message
        status = self.query_one("#status", Static)
        status.set_classes({"error": "error", "ok": "ok"}.get(level, ""))
        status.update(Text(message))

    def refresh_views(self) -> None:
        marks = (self.marks[0], self.marks[1])
        path = self.query_one(PathView)
        path.marks = marks
        path.refresh()
        for tl in self.query(TimelineView):
            tl.marks, tl.active = marks, self.active
            tl.refresh()
        self.query_one("#marks", Static).update(self._marks_text())
        self._path_title()
        self.update_preview()

    def _marks_text(self) -> Text:
        ex = self.execution
        if ex is None:
            return Text("")
        s, e = self.marks
        t = Text(no_wrap=True, overflow="ellipsis")
        styles = ["bold reverse magenta" if w == self.active else "bold magenta" for w in (0, 1)]
        t.append(f"[ start {s}", styles[0]).append(f"  t={ex.time_at(s):.2f} s   ")
        problem = self.selection().problem(len(ex))
        if problem:
            word = next((w for w in ("out of range", "empty", "reversed") if w in problem),
                        "invalid")
            t.append(f"{word} selection", "bold red")
        else:
            t.append(f"{e - s} points", "bold")
        t.append("\n").append(f"] end {e}", styles[1])
        t.append(f"  (excluded; last point t={ex.time_at(e - 1):.2f} s)")
        return t

    def update_preview(self) -> None:
        pane = self.query_one("#preview", Static)
        self.preview = None
        if self.execution is None or self.advising is None:
            pane.update(Text("no execution loaded", "dim"))
            return
        if self.op is None:
            pane.update(Text("pick an operator: keys 0-8, or up/down and enter in the list.\n"
                             "then p changes its parameter, c commits, l leaves the run as is.",
                             "dim"))
            return
        head = Text(no_wrap=False)
        head.append(f"{self.op.number} {self.op.description}", "bold")
        head.append(f" · {self._param_text()}", "bold cyan")
        if self.op.choices or self.op.number == 0:
            head.append(" (p)", "dim")
        head.append(f"\n{OPERATOR_HELP.get(self.op.number, self.op.parameter_doc)}", "italic")
        self._preview_gen += 1
        gen = self._preview_gen
        try:
            req = self.advising.preview_request(self.execution, self.op, self.param,
                                                self.selection())
        except AopiError as exc:
            self.set_status(str(exc), "error")
            pane.loading = False
            pane.update(Group(head, Text(f"cannot preview: {exc}", "bold red")))
            return
        self._preview_head = head
        pane.update(Group(head, Text("re-deriving the policy for this advice…", "italic yellow")))
        pane.loading = True
        self.run_worker(lambda: self._compute_preview(req, gen), thread=True, group="preview",
                        name=f"preview-{gen}", exclusive=True, exit_on_error=False)

    def _compute_preview(self, req: PreviewRequest, gen: int) -> tuple[int, PreviewResult]:
        # in a worker thread: numpy only (the dataset connection stays in the UI thread)
        return gen, compute_preview(req, cancelled=lambda: gen != self._preview_gen)

    def _show_preview(self, gen: int, result: PreviewResult) -> None:
        if gen != self._preview_gen or self.advising is None:
            return  # a newer selection or operator was asked for meanwhile
        pane = self.query_one("#preview", Static)
        pane.loading = False
        self.advising.adopt(result)
        pv = self.preview = result.preview
        table = actions_table(pv.source_idx, pv.times_s, pv.before_actions, pv.after_actions,
                              pv.policy_now, pv.policy_after, max_rows=6)
        foot = Text(f"executed→advised; policy: now→re-derived. {len(pv.selection)} points "
                    "would join D. c: commit", "dim")
        pane.update(Group(self._preview_head, table, foot))
        if self.op is not None and self._announce_op:
            self._announce_op = False
            self.set_status(f"op {self.op.number} {self.op.description} [{self._param_text()}] on "
                            f"{self.selection()}: c commits")

    @property
    def preview_busy(self) -> bool:
        """True while the preview's policy is being re-derived."""
        return bool(self.query_one("#preview", Static).loading)

    def _param_text(self) -> str:
        if self.op is None:
            return "-"
        if self.op.number == 0:
            if self.param is None:
                fp = self.execution.final_pose if self.execution else (0, 0, 0)
                return f"final pose ({fp[0]:.2f}, {fp[1]:.2f}, {fp[2]:.2f})"
            return "goal " + ",".join(f"{float(v):.2f}" for v in self.param)
        # past operator 0 the parameter is one of the operator's choices, or None
        return cast(str, self.param) if self.param is not None else "-"

    def refresh_history(self) -> None:
        hist = self.query_one("#history", OptionList)
        hist.clear_options()
        if self.execution is None or self.advising is None:
            return
        recs = self.advising.history(self.execution.run_id)
        in_d = [r for r in recs if not r.retracted]
        # the compact layout hides the history list: its gist goes in the preview's border
        self.query_one("#preview").border_subtitle = Text(
            f"{len(in_d)} advice in D on this run"
            + (f" · u undoes #{in_d[-1].id}" if in_d else ""))
        hist.add_options([Option(Text(short_advice(r), "strike dim" if r.retracted else ""),
                                 id=str(r.id))
                          for r in recs])
        if recs:
            hist.highlighted = len(recs) - 1

    # ------------------------------------------------------------------ selection actions
    def action_pick(self, which: int) -> None:
        self.active = int(which)
        self.refresh_views()

    def action_zoom(self) -> None:
        """Cycle the path view through the whole run, the selection and the goal region."""
        path = self.query_one(PathView)
        path.zoom = ZOOMS[(ZOOMS.index(path.zoom) + 1) % len(ZOOMS)]
        self._path_title()
        path.refresh()
        self.set_status(f"path zoom: {path.zoom}")

    def _set_mark(self, value: int) -> None:
        if self.execution is None:
            return
        self.marks[self.active] = min(max(int(value), 0), len(self.execution))
        self.refresh_views()
        problem = self.selection().problem(len(self.execution))
        if problem is None and self.op is None:
            self.set_status(f"selected {self.selection()} ({len(self.selection())} points)")

    def action_move(self, delta: int) -> None:
        self._set_mark(self.marks[self.active] + int(delta))

    def action_jump(self, end: int) -> None:
        if self.execution is not None:
            self._set_mark(len(self.execution) if int(end) else 0)

    def on_path_view_picked(self, message: PathView.Picked) -> None:
        # the end marker is exclusive: picking a point for it includes that point
        self._set_mark(message.index + (1 if self.active == 1 else 0))

    def on_timeline_view_picked(self, message: TimelineView.Picked) -> None:
        self._set_mark(message.index)

    def action_segment(self) -> None:
        def done(text: str | None) -> None:
            if not text:
                return
            try:
                sel = Selection.parse(text)
            except AdviceError as exc:
                self.set_status(str(exc), "error")
                return
            self.set_selection(sel)

        self.push_screen(TextPrompt("segment START:END (half-open, e.g. 120:150)", "120:150",
                                    str(self.selection())), done)

    def set_selection(self, sel: Selection) -> None:
        """Set both markers; an invalid selection is refused with a message and changes nothing."""
        if self.execution is None:
            return
        problem = sel.problem(len(self.execution))
        if problem is not None:
            self.set_status(problem, "error")
            return
        self.marks = [sel.start, sel.end]
        self.refresh_views()
        self.set_status(f"selected {sel} ({len(sel)} points)")

    # ------------------------------------------------------------------ operator actions
    def action_operator(self, number: int) -> None:
        spec = OPERATORS[int(number)]
        if self.op is not None and self.op.number == spec.number and spec.choices:
            self._cycle_param()
        else:
            self.op = spec
            self.param = spec.choices[0] if spec.choices else None
        ops = self.query_one("#ops", OptionList)
        if ops.highlighted != spec.number:
            ops.highlighted = spec.number
        self._announce_op = True   # said once the preview is ready (see _show_preview)
        self.refresh_views()

    def on_option_list_option_selected(self, event: OptionList.OptionSelected) -> None:
        if event.option_list.id == "ops" and event.option.id is not None:
            number = int(event.option.id)
            if self.op is None or self.op.number != number:
                self.action_operator(number)

    def _cycle_param(self) -> None:
        assert self.op is not None and self.op.choices
        choices = self.op.choices
        i = choices.index(self.param) if self.param in choices else -1
        self.param = choices[(i + 1) % len(choices)]

    def action_param(self) -> None:
        if self.op is None:
            self.set_status("pick an operator first (keys 0-8)", "error")
            return
        if self.op.choices:
            self._cycle_param()
            self.refresh_views()
            self.set_status(f"parameter: {self.param}")
            return
        if self.op.number == 0:
            def done(text: str | None) -> None:
                if text is None:
                    return
                try:
                    self.param = parse_param(0, text)
                except AdviceError as exc:
                    self.set_status(str(exc), "error")
                    return
                self.refresh_views()
                self.set_status(f"reset goal to {self._param_text()}")

            self.push_screen(TextPrompt("goal x,y,theta (m, m, rad); empty = the final pose",
                                        "2.0,-1.5,-0.8"), done)
            return
        self.set_status(f"operator {self.op.number} takes no parameter")

    # ------------------------------------------------------------------ decisions
    def action_commit(self) -> None:
        if self.execution is None or self.advising is None:
            return
        if self.op is None:
            self.set_status("pick an operator first (keys 0-8), then commit with c", "error")
            return
        try:
            advice_id = self.advising.commit(self.execution, self.op, self.param, self.selection())
        except AopiError as exc:
            self.set_status(f"not committed: {exc}", "error")
            return
        self.refresh_history()
        self.refresh_views()
        self.set_status(f"advice #{advice_id} committed: {len(self.selection())} points of op "
                        f"{self.op.number} [{self._param_text()}] on {self.selection()} joined D",
                        "ok")

    def action_leave(self) -> None:
        if self.execution is None or self.advising is None:
            return
        decision = self.advising.leave_as_is(self.execution)
        nxt = " n: next execution" if self.executor is not None else ""
        self.set_status(f"{decision.text}.{nxt}", "ok")

    def action_undo(self) -> None:
        if self.advising is None:
            return
        hist = self.query_one("#history", OptionList)
        if self.screen.has_class("compact"):
            # the history list is hidden: undo the latest advice on this run still in D
            live = [r for r in self.advising.history(self.execution.run_id if self.execution
                                                     else None) if not r.retracted]
            if not live:
                self.set_status("nothing to undo: no advice in D on this run", "error")
                return
            advice_id = live[-1].id
        elif hist.highlighted is None or hist.option_count == 0:
            self.set_status("nothing to undo: no advice on this run", "error")
            return
        else:
            advice_id = int(hist.get_option_at_index(hist.highlighted).id or 0)
        try:
            self.advising.undo(advice_id)
        except AopiError as exc:
            self.set_status(str(exc), "error")
            return
        self.refresh_history()
        self.refresh_views()
        self.set_status(f"advice #{advice_id} undone: its points left D", "ok")

    # ------------------------------------------------------------------ practice
    def action_next(self) -> None:
        if self.executor is None:
            self.set_status("no practice loop here: start 'aopi practice' to execute new goals",
                            "error")
            return
        if self.executing:
            self.set_status("an execution is already running (escape stops it)", "error")
            return
        self.executing = True
        self._live = []
        goal = getattr(self.executor, "next_goal", lambda: None)()
        self._live_goal = tuple(goal) if goal is not None else None
        if self._live_goal is not None and hasattr(self.executor, "on_tick"):
            self._live_timer = self.set_interval(LIVE_REFRESH_S, self._draw_live)
        self.set_status("executing the policy to the next practice goal… (escape stops the robot)")
        self.run_worker(self._execute, thread=True, exclusive=True, group="execute", name="execute",
                        exit_on_error=False)

    def _on_live_tick(self, rec: object) -> None:
        # the executing thread: a list append is atomic; the UI thread draws on its timer
        pose = getattr(rec, "pose", None)
        if pose is not None:
            measured = getattr(rec, "measured", (0.0, 0.0)) or (0.0, 0.0)
            self._live.append((float(pose[0]), float(pose[1]), float(pose[2]), float(measured[0])))

    def _draw_live(self) -> None:
        if not self.executing or self._live_goal is None:
            return
        path = self.query_one(PathView)
        pts = np.array(self._live[:], dtype=float).reshape(-1, 4)
        path.live = (pts, self._live_goal)
        path.refresh()

    def _end_live(self) -> None:
        if self._live_timer is not None:
            self._live_timer.stop()
            self._live_timer = None
        path = self.query_one(PathView)
        path.live = None
        path.refresh()

    def _execute(self) -> int:
        assert self.executor is not None
        return int(self.executor())

    def on_worker_state_changed(self, event: Worker.StateChanged) -> None:
        if event.worker.group == "preview":
            if event.state == WorkerState.SUCCESS and event.worker.result is not None:
                gen, result = event.worker.result
                self._show_preview(gen, result)
            elif event.state == WorkerState.ERROR:
                self.query_one("#preview", Static).loading = False
                self.set_status(f"preview failed: {event.worker.error}", "error")
            return
        if event.worker.group != "execute":
            return
        if event.state in (WorkerState.SUCCESS, WorkerState.ERROR, WorkerState.CANCELLED):
            self._end_live()
        if event.state == WorkerState.SUCCESS:
            self.executing = False
            # the execute worker runs _execute, which returns the new run's id
            run_id = cast(int, event.worker.result)
            try:
                self.show_run(run_id)
            except AopiError as exc:
                self.set_status(str(exc), "error")
                return
            self.set_status(f"run {event.worker.result} executed: advise it, l leaves it as is, "
                            "n runs the next goal", "ok")
        elif event.state in (WorkerState.ERROR, WorkerState.CANCELLED):
            self.executing = False
            err = event.worker.error
            if isinstance(err, AdviceError):  # e.g. the practice set is done
                self.set_status(str(err), "error")
            else:
                self.set_status(f"execution failed: {err}" if err else "execution cancelled",
                                "error")

    def _stop_executor(self) -> None:
        stop = getattr(self.executor, "stop", None)
        if self.executing and callable(stop):
            stop()

    def action_stop(self) -> None:
        if self.executing:
            self._stop_executor()
            self.set_status("stop requested: the robot gets a zero command", "error")
