"""``aopi show``: one stored run's summary, and a PNG of its path and speeds.

    aopi show 12 --dataset D.db                  # summary; figure to run-12.png
    aopi show 12 --dataset D.db --out fig.png
    aopi show 12 --dataset D.db --no-plot --json

The figure: the path against the goal (odometric, and the emulator's true pose where it was
recorded; the dotted circle is the 1 m success bound) beside the linear and yaw-rate
timelines, commanded against measured. The dataset is only read.
"""

from __future__ import annotations

import argparse
import os

from aopi_hw.cli.common import emit_json, open_dataset_read_only


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser("show", help="one run's summary and a PNG of its path and speeds",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("run", type=int, metavar="RUN", help="run id (see aopi runs)")
    p.add_argument("--dataset", required=True, help="dataset file")
    p.add_argument("--out", metavar="FILE.png", default=None,
                   help="where the figure goes (default run-RUN.png in the current directory)")
    p.add_argument("--dpi", type=int, default=100, metavar="N",
                   help="figure resolution, dots per inch (default 100: 1100x500 pixels)")
    p.add_argument("--no-plot", action="store_true", help="print the summary only")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from aopi_hw.advise.runview import plot_run, summarize

    out = None if args.no_plot else (args.out or f"run-{args.run}.png")
    from aopi_hw.errors import AopiError

    if out is not None and not out.lower().endswith(".png"):
        raise AopiError(f"--out {out}: the figure is a PNG; give a name ending in .png")
    if out is not None and not os.path.isdir(os.path.dirname(out) or "."):
        raise AopiError(f"--out {out}: the directory {os.path.dirname(out)} does not exist")
    if not 20 <= args.dpi <= 600:
        raise AopiError(f"--dpi must be within 20..600, got {args.dpi}")
    with open_dataset_read_only(args.dataset) as ds:
        info, pts = ds.run(args.run), ds.points(args.run)
    summary = summarize(info, pts)
    if out is not None:
        plot_run(info, pts, out, summary=summary, dpi=args.dpi)
    if args.json:
        emit_json({**summary.to_dict(), "figure": out})
    else:
        for line in summary.lines():
            print(line)
        if out is not None:
            print(f"figure: {out}")
    return 0
