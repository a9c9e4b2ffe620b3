"""The vectorised decoder agrees exactly with the scalar codec, column by column."""

from hypothesis import given
from hypothesis import strategies as st

from rmp_can import codec
from rmp_can.columnar import decode_columns
from rmp_can.errors import CodecError
from rmp_can.messages import GAIN_SCHEDULES, LAYOUTS, MODES, NAMES
from rmp_can.units import PROFILES, get_profile

ID_CHOICES = sorted(NAMES) + [0x414, 0x000]
ENUM_VALUES = {"mode": MODES, "gain_schedule": GAIN_SCHEDULES}


@given(st.lists(st.tuples(st.sampled_from(ID_CHOICES), st.binary(min_size=8, max_size=8)),
                min_size=1, max_size=60), st.sampled_from(sorted(PROFILES)))
def test_columns_equal_scalar_decode(frames, model):
    p = get_profile(model)
    can_ids = [i for i, _ in frames]
    cols = decode_columns(can_ids, b"".join(d for _, d in frames), p)
    seen = 0
    for name, c in cols.items():
        for row_pos, row in enumerate(c["index"]):
            seen += 1
            can_id, data = frames[row]
            if name == "unknown":
                assert can_id not in NAMES and c["id"][row_pos] == can_id
                continue
            if name == "invalid":
                try:
                    codec.decode(can_id, data, p)
                except CodecError:
                    continue
                raise AssertionError("row flagged invalid decodes fine")
            assert NAMES[can_id] == name
            d = codec.to_dict(codec.decode(can_id, data, p, strict=False), p)
            for field, col in c.items():
                if field == "index":
                    continue
                want = d[field]
                if field in ENUM_VALUES:
                    want = {v: k for k, v in ENUM_VALUES[field].items()}[want]
                got = col[row_pos]
                if isinstance(want, list):
                    assert tuple(got) == tuple(want), (name, field)
                else:
                    assert got == want and type(want)(got) == want, (name, field)
    assert seen == len(frames)


def test_every_field_of_every_message_has_a_column():
    frames = [(lay.can_id, bytes(8)) for lay in LAYOUTS]
    cols = decode_columns([i for i, _ in frames], b"".join(d for _, d in frames))
    for lay in LAYOUTS:
        assert {f.name for f in lay.fields} <= set(cols[lay.name]), lay.name
