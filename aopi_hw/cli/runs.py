"""``aopi runs``: list a dataset's runs (read-only).

    aopi runs --dataset D.db [--kind demonstration|execution] [--status S] [--json]

One row per run: id, kind, teacher, goal (x, y, theta), points, status, how it ended, strict
success and the final errors (position m, heading rad). ``D`` marks the runs whose points are
in the training set. Runs recorded before the end was stored show "-" there. ``--json``
prints every field under stable names (``RUN_FIELDS``) plus the run's provenance
(``changes``: discards, restores, relabels, keeps, with who, when and why).
"""

from __future__ import annotations

import argparse
import sys
from typing import TYPE_CHECKING

from aopi_hw.cli.common import dataset_argument, dataset_path, emit_json
from aopi_hw.store.ending import RunStatus

if TYPE_CHECKING:
    from aopi_hw.store.records import RunChange, RunInfo

#: The JSON fields of one run, in order (a contract: scripts read them).
RUN_FIELDS = ("id", "kind", "teacher", "status", "in_training", "kept", "goal", "start_pose",
              "n_points", "end_reason", "end_detail", "success", "end_pose_success",
              "position_error_m", "heading_error_rad", "final_pose", "final_pose_source",
              "robot_model", "software_version", "created_utc", "ended_utc", "notes", "meta",
              "changes")

_KIND = {"demonstration": "demo", "execution": "exec"}
_TEACHER = {"synthetic": "synth", "human": "human", "policy": "policy"}


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser("runs", help="list the runs of a dataset", description=__doc__,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    dataset_argument(p)
    p.add_argument("--kind", choices=("demonstration", "execution"), help="only runs of this kind")
    p.add_argument("--status", choices=[s.value for s in RunStatus],
                   help="only runs with this status")
    p.add_argument("--json", action="store_true", help="print JSON (stable field names)")
    p.set_defaults(func=run)


def run_dict(info: RunInfo, changes: list[RunChange]) -> dict[str, object]:
    """The JSON of one run (fields :data:`RUN_FIELDS`)."""
    return {
        "id": info.id, "kind": info.kind, "teacher": info.teacher, "status": info.status,
        "in_training": info.in_training, "kept": info.kept, "goal": list(info.goal),
        "start_pose": list(info.start_pose), "n_points": info.n_points,
        "end_reason": info.end_reason, "end_detail": info.end_detail, "success": info.success,
        "end_pose_success": info.end_pose_success, "position_error_m": info.position_error_m,
        "heading_error_rad": info.heading_error_rad,
        "final_pose": None if info.final_pose is None else list(info.final_pose),
        "final_pose_source": info.final_pose_source, "robot_model": info.robot_model,
        "software_version": info.software_version, "created_utc": info.created_utc,
        "ended_utc": info.ended_utc, "notes": info.notes, "meta": info.meta,
        "changes": [c.to_dict() for c in changes],
    }


def _num(v: float | None, fmt: str) -> str:
    return "-" if v is None else format(v, fmt)


def _goal_text(goal: tuple[float, float, float]) -> str:
    text = ",".join(f"{v:.1f}" for v in goal)
    return text if len(text) <= 15 else ",".join(f"{v:.0f}" for v in goal)


def table(infos: list[RunInfo]) -> list[str]:
    """The listing, one line per run; each line is 79 characters (wider only for run ids
    above 999 or runs of more than 99999 points): the end reason without its detail, the
    goal to 0.1 m / 0.1 rad (whole numbers when wider than 15 characters)."""
    lines = [f"{'id':>3} {'kind':4} {'teach':6} {'goal x,y,th':>15} {'pts':>5} {'status':12} "
             f"{'end':15} {'ok':2} {'e_xy':>4} {'e_th':>4}"]
    for r in infos:
        ok = "-" if r.success is None else ("ok" if r.success else "no")
        status = r.status + ("*" if r.in_training else "")
        lines.append(
            f"{r.id:>3} {_KIND.get(r.kind, r.kind):4} {_TEACHER.get(r.teacher, r.teacher)[:6]:6} "
            f"{_goal_text(r.goal):>15} {r.n_points:>5} {status:12} {(r.end_reason or '-')[:15]:15} "
            f"{ok:2} {_num(r.position_error_m, '4.2f')[:4]:>4} "
            f"{_num(r.heading_error_rad, '4.2f')[:4]:>4}")
    return lines


def run(args: argparse.Namespace) -> int:
    from aopi_hw.store.dataset import Dataset
    from aopi_hw.store.files import writer_alive

    with Dataset.open(dataset_path(args), mode="r") as ds:
        infos = ds.runs(kind=args.kind, status=args.status)
        changes = {r.id: ds.run_changes(r.id) for r in infos} if args.json else {}
    if args.json:
        emit_json([run_dict(r, changes[r.id]) for r in infos])
        return 0
    if not infos:
        print("no runs" + (" matching" if args.kind or args.status else ""))
        return 0
    print("\n".join(table(infos)))
    print("*: in D (training set); ok: strict success (at rest, e_xy < 1 m, e_th < pi/2)")
    for r in infos:
        if r.status == RunStatus.RECORDING and writer_alive(r.writer) is False:
            print(f"run {r.id}: still 'recording', but the process recording it is gone: the "
                  "next command that writes to the dataset closes it as interrupted",
                  file=sys.stderr)
    return 0
