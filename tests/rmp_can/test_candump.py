"""candump text parsing and `rmp-can decode`."""

import io
import json

import pytest

from rmp_can.candump import CandumpParseError, format_log_line, parse_line
from rmp_can.cli import main
from rmp_can.cli.decode import decode_stream


def test_log_form():
    f = parse_line("(1700000000.000000) can0 401#0007000200020008")
    assert f.timestamp == 1700000000.0 and f.channel == "can0" and f.can_id == 0x401
    assert f.data == bytes.fromhex("0007000200020008") and not f.is_extended


def test_plain_form_with_and_without_timestamp():
    f = parse_line("  can0  401   [8]  00 07 00 02 00 02 00 08")
    assert f.timestamp is None and f.can_id == 0x401 and f.data[1] == 7
    g = parse_line("(1700000000.500000)  vcan0  680   [8]  00 05 00 80 00 00 3E 57")
    assert g.timestamp == 1700000000.5 and g.channel == "vcan0"


def test_extended_and_remote():
    assert parse_line("(1.0) can0 12345678#00").is_extended
    assert parse_line("(1.0) can0 401#R").is_remote


@pytest.mark.parametrize("line", [
    "", "garbage", "(1.0) can0 401#000", "(1.0) can0 4011#00", "(1.0) can0 401#001122334455667788",
    "can0 401 [8] 00 01", "can0 401 [9] 00 01 02 03 04 05 06 07 08", "(1.0) can0 401##0",
    "(nan) can0 401#00", "can0 40G [1] 00",
])
def test_malformed_lines_raise_parse_error(line):
    with pytest.raises(CandumpParseError):
        parse_line(line)


def test_format_round_trip():
    line = format_log_line(12.5, "can0", 0x402, bytes(range(8)))
    f = parse_line(line)
    assert (f.timestamp, f.can_id, f.data) == (12.5, 0x402, bytes(range(8)))


def test_decode_stream_fields_and_errors():
    text = "\n".join([
        "(1700000000.000000) can0 402#000CFFF2004B18D4",
        "can0  406   [8]  00 01 00 00 02 7A 01 38",
        "this is not candump",
        "(1700000000.010000) can0 414#AA40000000000000",
        "(1700000000.020000) can0 401#0001",
        "(1700000000.030000) can0 413#00A6000000000000",
        "(1700000000.040000) can0 680#0005008000003E57",
    ])
    out, err = io.StringIO(), io.StringIO()
    bad = decode_stream(io.StringIO(text), out, err)
    recs = [json.loads(x) for x in out.getvalue().splitlines()]
    assert bad == 2
    assert "line 3" in err.getvalue() and "line 5" in err.getvalue()
    ws, pw, unk, cmd, cu = recs
    assert ws["name"] == "wheel_speeds" and ws["id"] == 0x402 and ws["t"] == 1700000000.0
    assert set(ws) >= {"left_wheel_mps", "right_wheel_mps", "yaw_rate_radps", "servo_frames"}
    assert ws["yaw_rate_radps"] < 0  # CCW-positive convention: raw +75 is clockwise
    assert pw == {"t": None, "id": 0x406, "name": "power", "mode": "tractor", "gain_schedule": "light",
                  "ui_battery_v": pytest.approx(9.325), "base_battery_v": 78.0}
    assert unk["name"] == "unknown" and unk["id"] == 0x414
    assert cmd["name"] == "command" and cmd["linear_mps"] == pytest.approx(0.5)
    assert cu["motors_enabled"] is True


def test_cli_exit_codes(tmp_path, capsys):
    good = tmp_path / "good.log"
    good.write_text("(1.0) can0 401#FFF9000FFFFF0009\n")
    assert main(["decode", str(good)]) == 0
    assert json.loads(capsys.readouterr().out)["name"] == "attitude"
    bad = tmp_path / "bad.log"
    bad.write_text("(1.0) can0 401#FFF9\n")
    assert main(["decode", str(bad)]) == 1
    assert main(["decode", "--model", "rmp50", str(good)]) == 0
    assert main(["decode", str(tmp_path / "missing.log")]) == 2
