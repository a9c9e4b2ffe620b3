"""``aopi export``: a run or a whole dataset as CSV, NumPy or a ROS 2 bag (MCAP storage).

    aopi export --dataset D.db --format csv --out D-csv/           # a directory of tables
    aopi export --dataset D.db --run 12 --format npz --out run12.npz
    aopi export --dataset D.db --run 12 --format rosbag2 --out run12_bag

rosbag2 writes a bag directory (metadata.yaml and one .mcap file) that opens in Foxglove and
replays with ros2 bag play: per run N, /run_N/odom and /run_N/true_odom (nav_msgs/Odometry:
odometric and true pose), /run_N/cmd_vel and /run_N/measured_vel (geometry_msgs/Twist) and
/run_N/can (can_msgs/Frame, the raw frames of the run's --can-log, when it was recorded).
It needs the export extra (pip install 'aopi-hw[export]'). The dataset is only read; an
existing --out is refused.
"""

from __future__ import annotations

import argparse

from aopi_hw.cli.common import emit_json, open_dataset_read_only


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    from aopi_hw.store.export import FORMATS

    p = sub.add_parser("export", help="write a run or a dataset as CSV, NumPy or a ROS 2 bag",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--dataset", required=True, help="dataset file")
    p.add_argument("--run", type=int, default=None, metavar="N",
                   help="export only run N (default: the whole dataset)")
    p.add_argument("--format", required=True, choices=FORMATS,
                   help="csv: a directory of tables; npz: one NumPy file; rosbag2: a bag "
                        "directory with MCAP storage")
    p.add_argument("--out", required=True, metavar="PATH", help="output path (must not exist)")
    p.add_argument("--json", action="store_true", help="print the export summary as JSON")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from aopi_hw.store.export import export

    with open_dataset_read_only(args.dataset) as ds:
        summary = export(ds, args.format, args.out, args.run)
    if args.json:
        emit_json(summary.to_dict())
    else:
        for line in summary.lines():
            print(line)
    return 0
