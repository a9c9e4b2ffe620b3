"""One run at a glance: its summary (how it ended, how close it got) and PNG figures of paths.

- :func:`summarize`: kind, teacher, goal, points, end reason, strict success, final errors and
  duration of a stored run, from the dataset alone (no robot, no policy).
- :func:`plot_run`: the run's path against its goal (odometric, and the emulator's true pose
  where it was recorded) beside its speed timelines (commanded vs measured, linear and yaw
  rate), as a PNG.
- :func:`plot_paths`: several paths and their goals on one figure (``aopi evaluate --plot``).

Figures are drawn with matplotlib's object API on the Agg canvas (no pyplot state, no display).
The final errors use the true pose where recorded (as the evaluation does: what a person
measuring the robot would find), else the odometric pose.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from aopi_hw.control.episode import SUCCESS_HEADING_RAD, SUCCESS_POSITION_M
from aopi_hw.learning.observation import pose_errors
from aopi_hw.store.dataset import RunInfo, RunPoints
from aopi_hw.store.ending import RunEnd
from aopi_hw.store.export import true_poses
from rmp_can.angles import wrap

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.patches import Circle

__all__ = ["PathSeries", "RunSummary", "plot_paths", "plot_run", "run_end_of", "summarize"]


def run_end_of(info: RunInfo) -> RunEnd | None:
    """How the run ended, as recorded (None for runs stored without it)."""
    for value in (getattr(info, "end", None), getattr(info, "end_reason", None),
                  info.meta.get("end"), info.meta.get("end_reason")):
        if isinstance(value, RunEnd):
            return value
        if isinstance(value, str) and value:
            detail = getattr(info, "end_detail", None)
            try:
                end = RunEnd.parse(value)
            except ValueError:
                continue
            return RunEnd(end.reason, end.detail or detail)
    return None


@dataclass(frozen=True)
class RunSummary:
    """What ``aopi show`` prints. Errors are None for a run without points; ``success`` is
    None when the run's end was not recorded (the strict rule needs it)."""

    run_id: int
    kind: str
    teacher: str
    status: str
    goal: tuple[float, float, float]
    n_points: int
    duration_s: float
    end: RunEnd | None
    final_pose: tuple[float, float, float] | None
    pose_source: str                       # "true" or "odometry"
    position_error_m: float | None
    heading_error_rad: float | None

    @property
    def end_pose_success(self) -> bool | None:
        if self.position_error_m is None or self.heading_error_rad is None:
            return None
        return (self.position_error_m < SUCCESS_POSITION_M
                and self.heading_error_rad < SUCCESS_HEADING_RAD)

    @property
    def success(self) -> bool | None:
        """The strict rule: ended at rest by its source, final pose inside the bounds."""
        if self.end is None or self.end_pose_success is None:
            return None
        return self.end.at_rest and self.end_pose_success

    def success_text(self) -> str:
        s = self.success
        if s is None:
            return ("unknown (end reason not recorded)" if self.end is None
                    else "unknown (no points)")
        return "yes" if s else "no"

    def lines(self) -> list[str]:
        g = self.goal
        out = [f"run {self.run_id}: {self.kind} by {self.teacher}, status {self.status}",
               (f"goal ({g[0]:.3f}, {g[1]:.3f}, {g[2]:.3f}); {self.n_points} points, "
                f"{self.duration_s:.1f} s"),
               f"ended: {self.end if self.end is not None else 'not recorded'}"]
        if self.final_pose is not None:
            fp = self.final_pose
            th = wrap(float(fp[2]))  # as the status lines show headings
            out.append(f"final pose ({fp[0]:.3f}, {fp[1]:.3f}, {th:.3f}) ({self.pose_source}); "
                       f"position error {self.position_error_m:.3f} m, heading error "
                       f"{self.heading_error_rad:.3f} rad")
        out.append(f"strict success: {self.success_text()} (ended at rest, e_xy < "
                   f"{SUCCESS_POSITION_M:g} m, e_theta < pi/2)")
        return out

    def to_dict(self) -> dict[str, object]:
        return {"run_id": self.run_id, "kind": self.kind, "teacher": self.teacher,
                "status": self.status, "goal": list(self.goal), "n_points": self.n_points,
                "duration_s": self.duration_s,
                "end_reason": self.end.reason.value if self.end else None,
                "end_detail": self.end.detail if self.end else None,
                "final_pose": list(self.final_pose) if self.final_pose else None,
                "pose_source": self.pose_source, "position_error_m": self.position_error_m,
                "heading_error_rad": self.heading_error_rad, "success": self.success,
                "end_pose_success": self.end_pose_success}


def summarize(info: RunInfo, points: RunPoints) -> RunSummary:
    """The summary of a stored run (see :class:`RunSummary`)."""
    n = len(points.t_s)
    truth = true_poses(points)
    final: tuple[float, float, float] | None = None
    source = "odometry"
    if n:
        if truth is not None and np.all(np.isfinite(truth[-1])):
            final, source = (float(truth[-1, 0]), float(truth[-1, 1]), float(truth[-1, 2])), "true"
        else:
            p = points.poses[-1]
            final = (float(p[0]), float(p[1]), float(p[2]))
    e_xy, e_th = pose_errors(info.goal, final) if final is not None else (None, None)
    goal = (float(info.goal[0]), float(info.goal[1]), float(info.goal[2]))
    return RunSummary(info.id, info.kind, info.teacher, info.status, goal, n,
                      float(points.t_s[-1]) if n else 0.0, run_end_of(info), final, source,
                      e_xy, e_th)


# ----------------------------------------------------------------------------- figures
def _figure(width_in: float, height_in: float, dpi: int) -> tuple[Figure, FigureCanvasAgg]:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width_in, height_in), dpi=dpi, layout="constrained")
    return fig, FigureCanvasAgg(fig)


def _save(fig: Figure, path: str | os.PathLike[str]) -> Path:
    out = Path(path)
    tmp = out.with_name(f".{out.name}.tmp.png")
    try:
        fig.savefig(tmp, format="png")
        os.replace(tmp, out)
    finally:
        if tmp.exists():
            tmp.unlink()
    return out


def _goal(ax: Axes, goal: Sequence[float], size_m: float, label: str | None = "goal") -> None:
    gx, gy, gth = (float(v) for v in goal)
    ax.add_patch(_circle((gx, gy), SUCCESS_POSITION_M))
    ax.annotate("", xy=(gx + size_m * math.cos(gth), gy + size_m * math.sin(gth)), xytext=(gx, gy),
                arrowprops={"arrowstyle": "-|>", "color": "black", "lw": 1.5})
    ax.plot([gx], [gy], marker="*", ms=12, color="black", ls="none", label=label)


def _circle(xy: tuple[float, float], r: float) -> Circle:
    from matplotlib.patches import Circle

    return Circle(xy, r, fill=False, ls=":", color="grey", lw=1.0)


def _heading(ax: Axes, pose: Sequence[float], size_m: float, color: str) -> None:
    x, y, th = (float(v) for v in pose)
    ax.annotate("", xy=(x + size_m * math.cos(th), y + size_m * math.sin(th)), xytext=(x, y),
                arrowprops={"arrowstyle": "-|>", "color": color, "lw": 1.2})


def plot_run(info: RunInfo, points: RunPoints, path: str | os.PathLike[str], *,
             summary: RunSummary | None = None, dpi: int = 100) -> Path:
    """Write the run's figure (path vs goal; v and w, commanded vs measured) to ``path`` (PNG)."""
    s = summary or summarize(info, points)
    fig, _ = _figure(11.0, 5.0, dpi)
    grid = fig.add_gridspec(2, 2, width_ratios=(1.1, 1.0))
    ax = fig.add_subplot(grid[:, 0])
    ax_v = fig.add_subplot(grid[0, 1])
    ax_w = fig.add_subplot(grid[1, 1], sharex=ax_v)
    p = points.poses
    truth = true_poses(points)
    span = max(float(np.ptp(p[:, 0])) if len(p) else 0.0, float(np.ptp(p[:, 1])) if len(p) else 0.0,
               abs(info.goal[0]), abs(info.goal[1]), 1.0)
    arrow_m = 0.08 * span
    if len(p):
        ax.plot(p[:, 0], p[:, 1], color="tab:blue", lw=1.5, label="odometry")
        if truth is not None:
            ax.plot(truth[:, 0], truth[:, 1], color="tab:orange", lw=1.2, ls="--",
                    label="true pose")
        ax.plot([p[0, 0]], [p[0, 1]], marker="o", color="tab:green", ls="none", label="start")
        fin = s.final_pose or tuple(p[-1])
        ax.plot([fin[0]], [fin[1]], marker="s", color="tab:red", ls="none",
                label=f"final ({s.pose_source})")
        _heading(ax, fin, arrow_m, "tab:red")
    _goal(ax, info.goal, arrow_m)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize="small")
    errs = ("" if s.position_error_m is None else
            f"e_xy {s.position_error_m:.2f} m, e_theta {s.heading_error_rad:.2f} rad, ")
    ax.set_title(f"run {info.id} ({info.kind}, {info.teacher}): "
                 f"{s.end if s.end is not None else 'end not recorded'}\n"
                 f"{errs}strict success {s.success_text()}", fontsize="medium")
    t = points.t_s
    for axis, k, unit, name in ((ax_v, 0, "m/s", "linear"), (ax_w, 1, "rad/s", "yaw rate")):
        axis.plot(t, points.commanded[:, k], color="tab:purple", lw=1.0, label="commanded")
        axis.plot(t, points.measured[:, k], color="tab:gray", lw=1.0, label="measured")
        axis.axhline(0.0, color="black", lw=0.5)
        axis.set_ylabel(f"{name} ({unit})")
        axis.grid(True, alpha=0.3)
        axis.legend(loc="best", fontsize="small")
    ax_w.set_xlabel("t (s)")
    ax_v.set_title(f"speeds over {s.duration_s:.1f} s ({s.n_points} points at 30 Hz)",
                   fontsize="medium")
    return _save(fig, path)


@dataclass(frozen=True)
class PathSeries:
    """One path for :func:`plot_paths`: poses (n, 3), its goal, and whether it succeeded."""

    poses: np.ndarray
    goal: tuple[float, float, float]
    success: bool | None = None
    label: str = ""


def plot_paths(series: Sequence[PathSeries], path: str | os.PathLike[str], *,
               title: str = "", dpi: int = 100) -> Path:
    """All paths with their goals on one figure (green: strict success, red: failure)."""
    fig, _ = _figure(7.5, 6.5, dpi)
    ax = fig.add_subplot(1, 1, 1)
    pts = [np.asarray(s.poses, float).reshape(-1, 3) for s in series]
    allxy = (np.vstack([p[:, :2] for p in pts if len(p)]
                       + [np.array([s.goal[:2] for s in series])])
             if series else np.zeros((1, 2)))
    arrow_m = 0.05 * max(float(np.ptp(allxy[:, 0])), float(np.ptp(allxy[:, 1])), 1.0)
    for i, (s, p) in enumerate(zip(series, pts, strict=True)):
        colour = {True: "tab:green", False: "tab:red", None: "tab:blue"}[s.success]
        if len(p):
            ax.plot(p[:, 0], p[:, 1], color=colour, lw=1.0, alpha=0.8)
            ax.plot([p[-1, 0]], [p[-1, 1]], marker=".", color=colour, ls="none")
        _goal(ax, s.goal, arrow_m, label="goals" if i == 0 else None)
        if s.label:
            ax.annotate(s.label, (s.goal[0], s.goal[1]), textcoords="offset points", xytext=(4, 4),
                        fontsize="x-small")
    ax.plot([0.0], [0.0], marker="o", color="black", ls="none", label="start")
    from matplotlib.lines import Line2D
    handles = [Line2D([], [], color="tab:green", label="success (strict)"),
               Line2D([], [], color="tab:red", label="failure")]
    ax.legend(handles=handles + ax.get_legend_handles_labels()[0], loc="best", fontsize="small")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.grid(True, alpha=0.3)
    n_ok = sum(1 for s in series if s.success)
    ax.set_title(title or f"{len(series)} paths, {n_ok} strict successes", fontsize="medium")
    return _save(fig, path)
