"""argparse value types shared by every command (``type=int_range(1, 10)``, ...): each
refuses a bad value with a one-line reason argparse prints beside the option."""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable

__all__ = ["MAX_SECONDS", "finite_float", "float_range", "int_range", "non_negative_seconds",
           "positive_float", "positive_seconds"]


def _number(text: str, what: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not {what}") from None


#: The longest time any option takes (s): one day. NaN, inf and 1e308 s would make a wait
#: never end; a longer session is a loop around the command.
MAX_SECONDS = 86400.0


def positive_seconds(text: str) -> float:
    """argparse type: a number of seconds in (0, :data:`MAX_SECONDS`] (NaN, inf and huge
    values would make a wait never end; they are refused with a clear message)."""
    v = _number(text, "a number of seconds")
    if not (0 < v <= MAX_SECONDS):
        raise argparse.ArgumentTypeError(f"{text!r} must be a number of seconds > 0 and <= "
                                         f"{MAX_SECONDS:.0f} (one day)")
    return v


def non_negative_seconds(text: str) -> float:
    """argparse type: a number of seconds in [0, :data:`MAX_SECONDS`]."""
    v = _number(text, "a number of seconds")
    if not (0 <= v <= MAX_SECONDS):
        raise argparse.ArgumentTypeError(f"{text!r} must be a number of seconds >= 0 and <= "
                                         f"{MAX_SECONDS:.0f} (one day)")
    return v


def finite_float(text: str) -> float:
    """argparse type: any finite number (NaN and inf refused)."""
    v = _number(text, "a number")
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"{text!r} must be a finite number")
    return v


def positive_float(text: str) -> float:
    """argparse type: a finite number > 0."""
    v = _number(text, "a number")
    if not (v > 0 and math.isfinite(v)):
        raise argparse.ArgumentTypeError(f"{text!r} must be a finite number > 0")
    return v


def float_range(low: float, high: float) -> Callable[[str], float]:
    """argparse type: a number in (low, high] (NaN refused)."""
    def parse(text: str) -> float:
        v = _number(text, "a number")
        if not (low < v <= high):
            raise argparse.ArgumentTypeError(f"{text!r} must be > {low:g} and <= {high:g}")
        return v
    parse.__name__ = "float_range"
    return parse


def int_range(low: int, high: int | None = None) -> Callable[[str], int]:
    """argparse type: a whole number in [low, high] (high None: no upper bound)."""
    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
        if v < low or (high is not None and v > high):
            raise argparse.ArgumentTypeError(
                f"{text!r} must be >= {low}" + ("" if high is None else f" and <= {high}"))
        return v
    parse.__name__ = "int_range"
    return parse
