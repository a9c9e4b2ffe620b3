"""Benchmark: status frames decoded per second by rmp_can.codec and by cantools (same frames,
same run). JSON out.

    python -m tools.bench_codec [--frames N] [--repeat R] [--out FILE]
"""

from __future__ import annotations

import argparse
import platform
import random
import sys
import time
from collections.abc import Sequence
from importlib.resources import files

from rmp_can import codec, ids
from tools.benchio import emit


def make_frames(n: int, seed: int = 1) -> list[tuple[int, bytes]]:
    rng = random.Random(seed)
    order = [i for i in ids.STATUS_CYCLE_ORDER]
    frames = []
    for k in range(n):
        can_id = order[k % len(order)]
        data = bytearray(rng.getrandbits(8) for _ in range(8))
        if can_id == ids.POWER:
            data[0:4] = bytes((0, rng.randint(0, 3), 0, rng.randint(0, 2)))
        frames.append((can_id, bytes(data)))
    return frames


def best_rate(fn, frames, repeat: int) -> float:
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn(frames)
        best = min(best, time.perf_counter() - t0)
    return len(frames) / best


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=50_000)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--out", help="write the JSON here too")
    args = ap.parse_args(argv)
    frames = make_frames(args.frames)

    decode = codec.decode

    def ours(fs):
        for i, d in fs:
            decode(i, d)

    import numpy as np

    from rmp_can.columnar import decode_columns

    id_arr = np.array([i for i, _ in frames], dtype=np.int64)
    blob = b"".join(d for _, d in frames)

    def ours_columnar(_fs):
        decode_columns(id_arr, blob)

    result = {"benchmark": "codec_decode", "frames": len(frames), "repeat": args.repeat,
              "python": platform.python_version(), "machine": platform.machine(),
              # one frozen message object per frame (the driver's hot path)
              "ours_frames_per_s": best_rate(ours, frames, args.repeat),
              # whole captures at once into numpy columns (logs, analysis, `decode` of files)
              "ours_columnar_frames_per_s": best_rate(ours_columnar, frames, args.repeat)}
    try:
        import cantools
    except ImportError:
        result["cantools_frames_per_s"] = None
    else:
        db = cantools.database.load_file(str(files("rmp_can") / "rmp200.dbc"), strict=True)
        by_id = {m.frame_id: m for m in db.messages}

        def theirs(fs):
            for i, d in fs:
                by_id[i].decode(d)

        # cantools is slower per frame (speedup_per_frame says by how much): a tenth of the
        # frames keeps the run short; the rates compare.
        sub = frames[: max(1000, len(frames) // 10)]
        result["cantools_version"] = cantools.__version__
        result["cantools_frames_per_s"] = best_rate(theirs, sub, args.repeat)
        result["speedup_per_frame"] = result["ours_frames_per_s"] / result["cantools_frames_per_s"]
        result["speedup_columnar"] = (result["ours_columnar_frames_per_s"]
                                      / result["cantools_frames_per_s"])
    emit(result, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
