"""Write ``samples/rmp200_capture.log``: a short candump -l capture of an RMP 200 status
stream (a slow left turn in tractor mode) built with rmp_can's own encoder, plus the
undocumented 0x414 frame real captures contain. ``make demo`` decodes it until the
emulator's main job replaces it."""

from __future__ import annotations

import argparse
import math
from collections.abc import Sequence

from rmp_can import codec
from rmp_can.candump import format_log_line
from rmp_can.messages import (
    Attitude,
    BodyDisplacement,
    CommandEcho,
    CUStatus,
    Header,
    MotorTorque,
    Power,
    UIHeartbeat,
    WheelDisplacement,
    WheelSpeeds,
)
from rmp_can.units import RMP200


def cycles(n: int, t0: float = 1700000000.0):
    p = RMP200
    v, w = 0.30, 0.25  # m/s, rad/s CCW
    half = p.track_m / 2
    for k in range(n):
        t = t0 + 0.01 * k
        s = v * 0.01 * k
        yaw = w * 0.01 * k
        lw, rw = v - w * half, v + w * half
        pitch = 0.02 * math.sin(0.5 * k)
        msgs = [
            Header(2032, (0x0504, 0x0D35, (0x0423 + 2 * k) & 0xFFFF)),
            Attitude(pitch, 0.01, -0.002, 0.0),
            UIHeartbeat((0, 0, 0x018A, 0)),
            CUStatus(0x0005, 0x0080, 0x0000, 0x3E57),
            WheelSpeeds(lw, rw, w, (6356 + k) & 0xFFFF),
            WheelDisplacement(lw * 0.01 * k, rw * 0.01 * k),
            BodyDisplacement(s, yaw),
            MotorTorque(0.8, 0.9),
            Power("tractor", "light", 9.325, 78.0),
            CommandEcho(codec.velocity_counts(v), codec.turn_counts(w)),
        ]
        for i, m in enumerate(msgs):
            can_id, data = codec.encode_frame(m, p)
            yield format_log_line(t + 1e-5 * i, "can0", can_id, data)
        if k % 5 == 0:
            yield format_log_line(t + 1e-4, "can0", 0x414, bytes.fromhex("AA40000000000000"))


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--cycles", type=int, default=10)
    ap.add_argument("--out", default="samples/rmp200_capture.log")
    args = ap.parse_args(argv)
    with open(args.out, "w", encoding="ascii") as fh:
        for line in cycles(args.cycles):
            fh.write(line + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
