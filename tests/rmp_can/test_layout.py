"""The layout table is the one home of each message's wire identity and of the status bits."""

import struct

import pytest

from rmp_can import codec, ids, messages
from rmp_can.messages import (
    LAYOUT_BY_ID,
    LAYOUTS,
    NAMES,
    STATUS_WORD_1_BITS,
    STATUS_WORD_2_BITS,
    CUStatus,
    StatusWord1,
    StatusWord2,
    both_sides,
)
from rmp_can.units import RMP200


def test_classes_get_id_and_name_from_the_table():
    for lay in LAYOUTS:
        assert lay.cls.CAN_ID == lay.can_id and lay.cls.NAME == lay.name
    assert set(NAMES) == set(codec.KNOWN_IDS) == set(ids.STATUS_CYCLE_ORDER) | ids.HOST_IDS
    assert len(set(NAMES.values())) == len(NAMES)


def test_every_layout_fills_the_payload():
    for lay in LAYOUTS:
        assert struct.calcsize(lay.struct_format) == 8, lay.name


def test_a_table_that_disagrees_with_its_dataclass_is_refused(monkeypatch):
    bad = LAYOUT_BY_ID[ids.ATTITUDE]
    swapped = messages.Layout(bad.can_id, bad.name, bad.cls, bad.sender, bad.dbc_name,
                              (bad.fields[1], bad.fields[0]) + bad.fields[2:])
    monkeypatch.setattr(messages, "LAYOUTS", (swapped,))
    with pytest.raises(AssertionError, match="layout fields"):
        messages._bind_layouts()


def test_decoders_follow_the_protocol_formulas_exactly():
    """Spot values from the protocol reference, computed by hand, equal to the bit."""
    p = RMP200
    att = codec.decode(ids.ATTITUDE, struct.pack(">hhhh", 446, -1, 0, 32767), p)
    assert att.pitch_rad == 446 / (7.8 * 180 / 3.141592653589793)
    ws = codec.decode(ids.WHEEL_SPEEDS, struct.pack(">hhhH", 332, -332, 100, 65535), p)
    assert (ws.left_wheel_mps, ws.right_wheel_mps) == (1.0, -1.0)
    assert ws.yaw_rate_radps == -100 / p.angle_counts_per_rad      # CW on the wire
    # int32 low word first: 0x0001_0002 = 65538 counts; -1 = 0xFFFF_FFFF
    wd = codec.decode(ids.WHEEL_DISPLACEMENT, struct.pack(">HHHH", 2, 1, 0xFFFF, 0xFFFF), p)
    assert wd.left_wheel_m == 65538 / 33215.0 and wd.right_wheel_m == -1 / 33215.0
    pw = codec.decode(ids.POWER, struct.pack(">HHHH", 2, 1, 632, 308), p)
    assert (pw.mode, pw.gain_schedule) == ("balance", "tall")
    assert pw.ui_battery_v == 1.4 + 0.0125 * 632 and pw.base_battery_v == 308 * 0.25


def test_generated_code_is_there_to_read():
    src = codec.generated_source()
    for lay in LAYOUTS:
        assert f"def _d{lay.can_id}(" in src and f"def _p{lay.can_id}(" in src


def test_status_bits_have_one_definition():
    assert STATUS_WORD_1_BITS[0x0080] == "motors_enabled"
    assert STATUS_WORD_2_BITS[0x02] == "estop_open"
    for table in (STATUS_WORD_1_BITS, STATUS_WORD_2_BITS):
        assert all(b & (b - 1) == 0 for b in table)             # single bits
        assert len(set(table.values())) == len(table)
    assert both_sides(StatusWord2.ESTOP_OPEN) == 0x0202
    assert CUStatus(0, 0, 0x0002).estop_open and CUStatus(0, 0, 0x0200).estop_open
    assert not CUStatus(0, StatusWord1.MOTORS_ENABLED, 0x0101).estop_open
    cu = CUStatus(0, int(StatusWord1.MOTORS_ENABLED | StatusWord1.SAFETY_SHUTDOWN_1), 0x8002)
    assert cu.motors_enabled and cu.faults == ["safety_shutdown_1", "estop_open_a"]
    assert "low_bus_voltage_b" in cu.flags



def test_generated_codec_is_what_the_table_gives(tmp_path, capsys):
    """rmp_can/_codec_gen.py is current: regenerating it changes nothing."""
    from rmp_can import codegen
    assert codegen.main(["--check"]) == 0
    stale = tmp_path / "gen.py"
    stale.write_text(codegen.render().replace("_round(", "round("), encoding="utf-8")
    assert codegen.main(["--check", "--out", str(stale)]) == 1
    assert "python -m rmp_can.codegen" in capsys.readouterr().err


def test_cycle_packers_equal_per_message_packers():
    """The generated one-struct cycle packers (CAN and USB orders) and the composed packer of
    any other order give exactly the per-message packers' payloads, and refuse alike."""
    import random

    from rmp_can import codegen
    from rmp_can.codec import cycle_packer, packer
    from rmp_can.errors import CodecError
    from rmp_can.units import PROFILES
    rng = random.Random(5)

    def values(lay):
        out = []
        for f in lay.fields:
            if f.kind == "words":
                out.append(tuple(rng.randrange(0x10000) for _ in range(f.n)))
            elif f.kind == "enum":
                out.append(rng.choice(list(f.values.values())))
            elif f.scale or f.per_count:
                out.append(rng.uniform(2.0, 60.0) if f.per_count else rng.uniform(-20, 20))
            else:
                out.append(rng.randrange(0, 0x7FFF))
        return out

    orders = list(codegen.CYCLE_ORDERS) + [(ids.WHEEL_SPEEDS, ids.HEADER)]
    for name in sorted(PROFILES):
        p = PROFILES[name]
        for order in orders:
            pack = cycle_packer(order, p)
            for _ in range(50):
                per = [values(LAYOUT_BY_ID[i]) for i in order]
                flat = [x for v in per for f in v for x in (f if isinstance(f, tuple) else (f,))]
                want = [(i, packer(i)(p, *v)) for i, v in zip(order, per, strict=True)]
                assert pack(*flat) == want
            flat[0] = float("nan") if order[0] != ids.HEADER else -1
            with pytest.raises(CodecError):
                pack(*flat)
