"""Runs out of the dataset in the field's formats: CSV, NumPy and ROS 2 bags (MCAP storage).

- ``csv``: a directory of ``runs.csv``, ``points.csv``, ``advice.csv``, ``advice_points.csv``
  (and ``training_set.csv`` for a whole dataset), from :func:`export_csv`.
- ``npz``: one NumPy file, from :func:`export_npz` (loads with ``allow_pickle=False``).
- ``rosbag2``: a bag directory (``metadata.yaml`` + one ``.mcap`` file) written with the
  ``rosbags`` library, so it opens in Foxglove and replays with ``ros2 bag play``. Per run
  ``N``, on the run's own time line (t = 0 at the run's ``created_utc``):

  ========================  ===========================  ===========================================
  topic                     type                         content
  ========================  ===========================  ===========================================
  ``/run_N/odom``           ``nav_msgs/msg/Odometry``    the odometric pose, frame ``odom`` ->
                                                         ``base_link``; twist = measured speeds
  ``/run_N/true_odom``      ``nav_msgs/msg/Odometry``    the emulator's true pose where recorded
                                                         (frame ``world``); twist zero
  ``/run_N/cmd_vel``        ``geometry_msgs/msg/Twist``  the command that went on the wire
  ``/run_N/measured_vel``   ``geometry_msgs/msg/Twist``  linear / yaw rate from the wheel encoders
  ``/run_N/can``            ``can_msgs/msg/Frame``       the raw frames of the run's ``--can-log``
                                                         (header ``frame_id`` ``rx`` / ``tx``)
  ========================  ===========================  ===========================================

  ``can_msgs/msg/Frame`` is ros2 ``can_msgs``'s definition (header, id, is_rtr, is_extended,
  is_error, dlc, data[8]), embedded in the bag. A run recorded without ``--can-log`` has no
  ``can`` topic, and the summary says so. The run's record (goal, kind, teacher, status,
  meta) is in the bag's ``custom_data``.

Exports never write to the dataset, and never leave a partial output behind: everything is
written under a temporary name beside ``out`` and renamed into place at the end; an existing
``out`` is refused.
"""

from __future__ import annotations

import csv
import json
import logging
import math
import os
import shutil
import tempfile
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from aopi_hw.errors import AopiError
from aopi_hw.store.dataset import Dataset, RunInfo, RunPoints

if TYPE_CHECKING:
    import can
    from rosbags.interfaces import Connection
    from rosbags.rosbag2 import StoragePlugin as BagStoragePlugin
    from rosbags.rosbag2 import Writer as BagWriter
    from rosbags.typesys.store import MsgType, Typestore

#: How a message goes into the bag: role (topic), message type, time (ns), message.
_Put = Callable[[str, str, int, object], None]

__all__ = ["CAN_FRAME_MSG", "FORMATS", "ExportSummary", "export", "export_csv", "export_npz",
           "run_time_base_ns", "topics_for"]

log = logging.getLogger(__name__)

FORMATS = ("csv", "npz", "rosbag2")

#: ros2 can_msgs/msg/Frame (ros_canopen / ros2_socketcan), embedded in every bag.
CAN_FRAME_MSG = """std_msgs/Header header
uint32 id
bool is_rtr
bool is_extended
bool is_error
uint8 dlc
uint8[8] data
"""

_EXPORT_HINT = "install the export extra: pip install 'aopi-hw[export]' (rosbags)"


class ExportError(AopiError):
    """An export cannot be written (bad output path, missing library); nothing was written."""


@dataclass
class ExportSummary:
    """What an export wrote: ``messages`` per topic (rosbag2) and ``notes`` for the user."""

    format: str
    path: Path
    run_ids: list[int]
    files: list[Path] = field(default_factory=list)
    messages: dict[str, int] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)

    def lines(self) -> list[str]:
        out = [f"wrote {self.format} of {len(self.run_ids)} run(s) to {self.path}"]
        for f in self.files:
            out.append(f"  {f.name}")
        for topic, n in self.messages.items():
            out.append(f"  {topic}: {n} messages")
        out.extend(f"note: {n}" for n in self.notes)
        return out

    def to_dict(self) -> dict[str, object]:
        return {"format": self.format, "path": str(self.path), "run_ids": self.run_ids,
                "files": [str(f) for f in self.files], "messages": self.messages,
                "notes": self.notes}


def topics_for(run_id: int) -> dict[str, str]:
    """The bag topics of run ``run_id``, by role."""
    base = f"/run_{run_id}"
    return {"odom": f"{base}/odom", "true_odom": f"{base}/true_odom", "cmd_vel": f"{base}/cmd_vel",
            "measured_vel": f"{base}/measured_vel", "can": f"{base}/can"}


def run_time_base_ns(info: RunInfo) -> int:
    """Bag time (ns since the epoch) of the run's t_s = 0: its ``created_utc``."""
    return round(datetime.fromisoformat(info.created_utc).timestamp() * 1e9)


def export(ds: Dataset, fmt: str, out: str | os.PathLike[str], run_id: int | None = None
           ) -> ExportSummary:
    """Write run ``run_id`` (None: the whole dataset) of ``ds`` as ``fmt`` to ``out``."""
    if fmt not in FORMATS:
        raise ExportError(f"unknown export format {fmt!r}; one of {', '.join(FORMATS)}")
    out_path = Path(out)
    if out_path.exists() or out_path.is_symlink():
        raise ExportError(f"{out_path} exists; exports never overwrite "
                          "(remove it or pick another path)")
    parent = out_path.parent if str(out_path.parent) else Path(".")
    if not parent.is_dir():
        raise ExportError(f"{parent} is not a directory")
    run_ids = [ds.run(run_id).id] if run_id is not None else [r.id for r in ds.runs()]
    if fmt == "rosbag2":
        writer = _load_rosbags()  # before anything is written
    with _staging(out_path, directory=fmt != "npz") as tmp:
        summary = ExportSummary(fmt, out_path, run_ids)
        if fmt == "csv":
            files = export_csv(ds, tmp, run_id)
            summary.files = [out_path / f.name for f in files]
        elif fmt == "npz":
            export_npz(ds, tmp, run_id)
            summary.files = [out_path]
        else:
            _write_bag(ds, run_ids, tmp, writer, summary)
    return summary


# ----------------------------------------------------------------------------- csv and npz
#: (table, SQL filter for one run) of the exported tables, in export order.
_EXPORT_TABLES: tuple[tuple[str, str], ...] = (
    ("runs", "id = ?"),
    ("points", "run_id = ?"),
    ("advice", "run_id = ?"),
    ("advice_points", "advice_id IN (SELECT id FROM advice WHERE run_id = ?)"),
    ("run_changes", "run_id = ?"),
)


def _table(ds: Dataset, name: str, where: str | None = None, run_id: int | None = None
           ) -> tuple[list[str], list[tuple[object, ...]]]:
    # name and where come from the fixed _EXPORT_TABLES, never from a caller
    if run_id is None:
        cur = ds._c.execute(f"SELECT * FROM {name}")
    else:
        cur = ds._c.execute(f"SELECT * FROM {name} WHERE {where}", (int(run_id),))
    return [d[0] for d in cur.description], cur.fetchall()


def export_npz(ds: Dataset, path: str | os.PathLike[str], run_id: int | None = None) -> Path:
    """Write every table of ``ds`` plus D to ``path`` (.npz; loads with ``allow_pickle=False``).

    Keys are ``<table>.<column>`` (text columns as unicode arrays, NULL -> NaN or '') and
    ``train.Z``, ``train.A``, ``train.groups``. With ``run_id``: only that run's rows
    (its ``runs`` row, its points, its advice and their points, its provenance) and no
    ``train.*`` keys.
    """
    if run_id is not None:
        ds.run(run_id)
    arrays: dict[str, np.ndarray] = {}
    for name, where in _EXPORT_TABLES:
        cols, rows = _table(ds, name, where, run_id)
        for j, col in enumerate(cols):
            vals = [r[j] for r in rows]
            if any(isinstance(v, str) for v in vals):
                arrays[f"{name}.{col}"] = np.array(["" if v is None else v for v in vals],
                                                   dtype=np.str_)
            else:
                arrays[f"{name}.{col}"] = np.array([np.nan if v is None else v for v in vals],
                                                   dtype=float)
    if run_id is None:
        z, a, g = ds.training_set()
        arrays.update({"train.Z": z, "train.A": a, "train.groups": g})
    out = Path(path)
    with open(out, "wb") as fh:
        np.savez(fh, **arrays)  # type: ignore[arg-type]
    return out


def export_csv(ds: Dataset, directory: str | os.PathLike[str],
               run_id: int | None = None) -> list[Path]:
    """Write ``runs.csv``, ``points.csv``, ``advice.csv``, ``advice_points.csv``,
    ``run_changes.csv`` (provenance) and ``training_set.csv`` (z0, z1, z2, v_mps, w_radps,
    group) of ``ds`` into ``directory``.
    With ``run_id``: the same files (same columns) holding only that run's rows, and no
    ``training_set.csv``."""
    if run_id is not None:
        ds.run(run_id)
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    written = []
    for name, where in _EXPORT_TABLES:
        cols, rows = _table(ds, name, where, run_id)
        written.append(_write_csv(d / f"{name}.csv", cols, rows))
    if run_id is None:
        z, a, g = ds.training_set()
        rows2 = [(*z[i].tolist(), *a[i].tolist(), int(g[i])) for i in range(len(g))]
        written.append(_write_csv(d / "training_set.csv",
                                  ["z0", "z1", "z2", "v_mps", "w_radps", "group"], rows2))
    return written


def _write_csv(path: Path, cols: Sequence[str], rows: Iterable[Sequence[object]]) -> Path:
    with open(path, "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(cols)
        for r in rows:
            w.writerow(["" if v is None else (repr(v) if isinstance(v, float) else v)
                        for v in r])
    return path


# ----------------------------------------------------------------------------- staging
class _staging:
    """A temporary path beside ``out`` (a directory path for bags and CSV) that becomes
    ``out`` on success and is removed on any error."""

    def __init__(self, out: Path, directory: bool) -> None:
        self.out, self.directory = out, directory
        self.tmpdir: str | None = None

    def __enter__(self) -> Path:
        self.tmpdir = tempfile.mkdtemp(prefix=f".{self.out.name}.", dir=self.out.parent or ".")
        return Path(self.tmpdir) / self.out.name

    def __exit__(self, exc_type: object, exc: object, tb: object) -> None:
        assert self.tmpdir is not None
        try:
            if exc_type is None:
                staged = Path(self.tmpdir) / self.out.name
                if self.out.exists():
                    raise ExportError(f"{self.out} appeared while exporting; left it alone")
                os.rename(staged, self.out)
        finally:
            shutil.rmtree(self.tmpdir, ignore_errors=True)


# ----------------------------------------------------------------------------- rosbag2
@dataclass
class _Rosbags:
    Writer: type[BagWriter]
    StoragePlugin: type[BagStoragePlugin]
    typestore: Typestore


def _load_rosbags() -> _Rosbags:
    try:
        from rosbags.rosbag2 import StoragePlugin, Writer
        from rosbags.typesys import Stores, get_types_from_msg, get_typestore
    except ImportError as exc:
        raise ExportError(f"the rosbag2 export needs the rosbags library ({exc}): "
                          f"{_EXPORT_HINT}") from exc
    store = get_typestore(Stores.ROS2_HUMBLE)
    store.register(get_types_from_msg(CAN_FRAME_MSG, "can_msgs/msg/Frame"))
    return _Rosbags(Writer, StoragePlugin, store)


def _stamp(ts: Typestore, ns: int) -> MsgType:
    return ts.types["builtin_interfaces/msg/Time"](sec=ns // 1_000_000_000,
                                                   nanosec=ns % 1_000_000_000)


def _odometry(ts: Typestore, ns: int, frame: str, child: str, pose: np.ndarray,
              twist: tuple[float, float]) -> MsgType:
    t = ts.types
    th = float(pose[2])
    return t["nav_msgs/msg/Odometry"](
        header=t["std_msgs/msg/Header"](stamp=_stamp(ts, ns), frame_id=frame),
        child_frame_id=child,
        pose=t["geometry_msgs/msg/PoseWithCovariance"](
            pose=t["geometry_msgs/msg/Pose"](
                position=t["geometry_msgs/msg/Point"](x=float(pose[0]), y=float(pose[1]), z=0.0),
                orientation=t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=math.sin(th / 2),
                                                              w=math.cos(th / 2))),
            covariance=np.zeros(36, dtype=np.float64)),
        twist=t["geometry_msgs/msg/TwistWithCovariance"](
            twist=_twist(ts, twist), covariance=np.zeros(36, dtype=np.float64)))


def _twist(ts: Typestore, vw: tuple[float, float]) -> MsgType:
    v3 = ts.types["geometry_msgs/msg/Vector3"]
    return ts.types["geometry_msgs/msg/Twist"](linear=v3(x=float(vw[0]), y=0.0, z=0.0),
                                               angular=v3(x=0.0, y=0.0, z=float(vw[1])))


def true_poses(points: RunPoints) -> np.ndarray | None:
    """(n, 3) true poses from each point's ``extra.true_pose`` (simulation), NaN rows where a
    point has none; None when no point has one."""
    rows = [e.get("true_pose") if isinstance(e, dict) else None for e in points.extra]
    if not any(r is not None for r in rows):
        return None
    return np.array([r if r is not None else [np.nan] * 3 for r in rows],
                    dtype=float).reshape(-1, 3)


def _write_bag(ds: Dataset, run_ids: list[int], path: Path, rb: _Rosbags,
               summary: ExportSummary) -> None:
    ts = rb.typestore
    with rb.Writer(path, version=9, storage_plugin=rb.StoragePlugin.MCAP) as w:
        runs_meta = []
        for rid in run_ids:
            info, pts = ds.run(rid), ds.points(rid)
            runs_meta.append({"id": info.id, "kind": info.kind, "teacher": info.teacher,
                              "goal": list(info.goal), "status": info.status,
                              "created_utc": info.created_utc, "robot_model": info.robot_model,
                              "meta": info.meta})
            _write_run(w, ts, info, pts, summary)
        w.set_custom_data("aopi.runs", json.dumps(runs_meta, allow_nan=False))
        w.set_custom_data("aopi.dataset", str(ds.path))


def _write_run(w: BagWriter, ts: Typestore, info: RunInfo, pts: RunPoints,
               summary: ExportSummary) -> None:
    topics = topics_for(info.id)
    base = run_time_base_ns(info)
    n = len(pts.t_s)
    if n == 0:
        summary.notes.append(f"run {info.id} has no points: only its record is in the bag")
    times = [base + round(t * 1e9) for t in pts.t_s]
    conns: dict[str, Connection] = {}

    def put(role: str, msgtype: str, ns: int, msg: object) -> None:
        if role not in conns:
            conns[role] = w.add_connection(topics[role], msgtype, typestore=ts)
        w.write(conns[role], ns, ts.serialize_cdr(msg, msgtype))
        summary.messages[topics[role]] = summary.messages.get(topics[role], 0) + 1

    truth = true_poses(pts)
    for k in range(n):
        meas = pts.measured[k]
        mv = (0.0, 0.0) if not np.all(np.isfinite(meas)) else (float(meas[0]), float(meas[1]))
        put("odom", "nav_msgs/msg/Odometry", times[k],
            _odometry(ts, times[k], "odom", "base_link", pts.poses[k], mv))
        if truth is not None and np.all(np.isfinite(truth[k])):
            put("true_odom", "nav_msgs/msg/Odometry", times[k],
                _odometry(ts, times[k], "world", "base_link", truth[k], (0.0, 0.0)))
        if np.all(np.isfinite(pts.commanded[k])):
            put("cmd_vel", "geometry_msgs/msg/Twist", times[k], _twist(ts, tuple(pts.commanded[k])))
        if np.all(np.isfinite(meas)):
            put("measured_vel", "geometry_msgs/msg/Twist", times[k], _twist(ts, mv))
    if truth is None and n:
        summary.notes.append(f"run {info.id} has no true pose (recorded on a robot, not the "
                             "emulator): no true_odom topic")
    _write_can(ts, info, pts, base, put, summary)


def can_frames_of_run(info: RunInfo, points: RunPoints) -> tuple[Path | None, str | None]:
    """The run's raw CAN log and why it cannot be used (None when it can)."""
    log_path = info.meta.get("can_log")
    if not log_path:
        return None, (f"run {info.id} has no raw CAN log (record it with --can-log FILE): "
                      "no can topic")
    p = Path(log_path)
    if not p.is_file():
        return p, f"run {info.id}'s raw CAN log {p} is not there any more: no can topic"
    return p, None


def _run_start_s(info: RunInfo) -> float | None:
    """The CAN log's time of the run's t_s = 0, from the run's meta."""
    key = "clock_start_s" if info.meta.get("can_log_timebase") == "clock" else "wall_start_s"
    v = info.meta.get(key)
    return float(v) if isinstance(v, (int, float)) else None


def iter_can_log(path: Path) -> Iterator[can.Message]:
    """The frames of a python-can log (any format :class:`can.LogReader` reads)."""
    import can

    reader = can.LogReader(str(path))
    try:
        yield from reader
    finally:
        stop = getattr(reader, "stop", None)
        if stop is not None:
            stop()


def _write_can(ts: Typestore, info: RunInfo, pts: RunPoints, base: int, put: _Put,
               summary: ExportSummary) -> None:
    path, problem = can_frames_of_run(info, pts)
    if problem is not None or path is None:
        summary.notes.append(problem or f"run {info.id}: no can topic")
        return
    start = _run_start_s(info)
    if start is None:
        summary.notes.append(f"run {info.id} did not record when it started on the log's clock: "
                             "no can topic")
        return
    # the run's last tick plus one period of slack for the command it sent
    end = start + (float(pts.t_s[-1]) if len(pts.t_s) else 0.0) + 0.1
    kept = outside = 0
    for msg in iter_can_log(path):
        if not (start <= msg.timestamp <= end):
            outside += 1  # warm-up before the first tick, or frames after the run
            continue
        ns = base + round((msg.timestamp - start) * 1e9)
        put("can", "can_msgs/msg/Frame", ns, can_frame_message(ts, ns, msg))
        kept += 1
    if not kept:
        summary.notes.append(f"run {info.id}: its raw CAN log {path} holds no frame within the run")
    elif outside:
        summary.notes.append(f"run {info.id}: {outside} frames of {path} outside the run "
                             "were left out")


def can_frame_message(ts: Typestore, ns: int, msg: can.Message) -> MsgType:
    """A ``can_msgs/msg/Frame`` for a python-can message (``frame_id`` rx or tx)."""
    t = ts.types
    data = bytes(msg.data)[:8]
    buf = np.zeros(8, dtype=np.uint8)
    buf[:len(data)] = np.frombuffer(data, dtype=np.uint8)
    return t["can_msgs/msg/Frame"](
        header=t["std_msgs/msg/Header"](stamp=_stamp(ts, ns), frame_id="rx" if msg.is_rx else "tx"),
        id=int(msg.arbitration_id), is_rtr=bool(msg.is_remote_frame),
        is_extended=bool(msg.is_extended_id), is_error=bool(msg.is_error_frame),
        dlc=int(msg.dlc), data=buf)
