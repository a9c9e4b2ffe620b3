"""The project conventions: int32 low-word-first, modular deltas, model profiles."""

import pytest
from hypothesis import given
from hypothesis import strategies as st

from rmp_can.errors import ConfigurationError
from rmp_can.units import (
    RMP200,
    counter_delta16,
    counter_delta32,
    get_profile,
    int32_from_words,
    words_from_int32,
    wrap_int32,
)

i32 = st.integers(-(1 << 31), (1 << 31) - 1)


@given(i32)
def test_words_round_trip(v):
    assert int32_from_words(*words_from_int32(v)) == v


def test_low_word_first():
    assert int32_from_words(0xFE06, 0xFFFF) == -506
    assert words_from_int32(-506) == (0xFE06, 0xFFFF)


@given(i32, st.integers(-(1 << 30), 1 << 30))
def test_modular_delta_across_wrap(start, step):
    assert counter_delta32(wrap_int32(start + step), start) == step


def test_delta_at_the_wrap_point():
    assert counter_delta32(-(1 << 31), (1 << 31) - 1) == 1
    assert counter_delta16(0, 0xFFFF) == 1


def test_profiles():
    assert get_profile() is RMP200
    assert get_profile("RMP-50").name == "rmp50"
    assert get_profile("rmp400").balancing is False
    assert RMP200.track_m == pytest.approx(0.540, abs=1e-3)
    assert get_profile("rmp100").track_m == pytest.approx(0.464, abs=1e-3)
    with pytest.raises(ConfigurationError, match="unknown RMP model"):
        get_profile("rmp9000")
