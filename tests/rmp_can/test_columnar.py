"""The vectorised decoder agrees exactly with the scalar codec."""

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from rmp_can import codec, ids
from rmp_can.columnar import decode_columns
from rmp_can.errors import CodecError
from rmp_can.messages import MODES, GAIN_SCHEDULES

ID_CHOICES = sorted(ids.NAMES) + [0x414, 0x000]


@given(st.lists(st.tuples(st.sampled_from(ID_CHOICES), st.binary(min_size=8, max_size=8)),
                min_size=1, max_size=60))
def test_columns_equal_scalar_decode(frames):
    can_ids = [i for i, _ in frames]
    cols = decode_columns(can_ids, b"".join(d for _, d in frames))
    seen = 0
    for name, c in cols.items():
        for row_pos, row in enumerate(c["index"]):
            seen += 1
            can_id, data = frames[row]
            if name == "unknown":
                assert can_id not in ids.NAMES
                continue
            if name == "invalid":
                try:
                    codec.decode(can_id, data)
                except CodecError:
                    continue
                raise AssertionError("row flagged invalid decodes fine")
            msg = codec.decode(can_id, data, strict=False)
            d = codec.to_dict(msg)
            for field, col in c.items():
                if field in ("index", "words"):
                    continue
                want = d[field]
                if field == "mode":
                    want = list(MODES.values()).index(want)
                if field == "gain_schedule":
                    want = list(GAIN_SCHEDULES.values()).index(want)
                assert col[row_pos] == want, (name, field)
            if "words" in c:
                assert tuple(c["words"][row_pos]) == tuple(np.frombuffer(data, ">u2"))
    assert seen == len(frames)
