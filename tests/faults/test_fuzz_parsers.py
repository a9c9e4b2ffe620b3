"""Bad bytes everywhere, the short version (the million-input run is ``tools/fuzz.py``, wired
as ``make fuzz``): the codec, the USB deframer and the candump-line parser under hypothesis,
a few thousand examples each. Only the package's own errors may escape."""

from __future__ import annotations

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from rmp_can import usbframe
from rmp_can.candump import CandumpParseError, parse_line
from tools import fuzz as fz

FUZZ = settings(max_examples=3000, deadline=None, derandomize=True,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


@pytest.mark.parametrize("target", sorted(fz.TARGETS))
def test_target_under_hypothesis(target):
    fn = fz.TARGETS[target]

    @FUZZ
    @given(st.binary(max_size=96))
    def run(data):
        fn(data)
    run()


@FUZZ
@given(st.text(max_size=80))
def test_candump_parse_line_on_any_text(text):
    fz.target_candump(b"\x00" + text.encode("latin-1", "replace"))


@settings(max_examples=2000, deadline=None, derandomize=True)
@given(st.lists(st.binary(max_size=40), max_size=12))
def test_deframer_in_any_pieces_equals_all_at_once(pieces):
    whole = usbframe.USBDeframer()
    bits = usbframe.USBDeframer()
    a = whole.feed(b"".join(pieces))
    b = [f for p in pieces for f in bits.feed(p)]
    assert a == b and whole.stats == bits.stats


def test_random_engine_runs_and_counts():
    counts = fz.run_random(2000, seed=1)
    assert sum(counts.values()) == 2000 and all(counts.values())


def test_fuzz_main_reports_json(capsys):
    assert fz.main(["--engine", "random", "--iterations", "400"]) == 0
    assert '"iterations": 400' in capsys.readouterr().out


def test_regression_three_digit_id_above_7ff_is_not_a_standard_frame():
    """Found by the fuzzer: ``FFF#00`` parsed as a standard frame with id 0xFFF."""
    for line in ("(1.0) can0 FFF#00", "can0  800   [0]", "(2.5) vcan0 9A3#01"):
        with pytest.raises(CandumpParseError, match="11 bits"):
            parse_line(line)
    assert parse_line("(1.0) can0 7FF#00").can_id == 0x7FF
