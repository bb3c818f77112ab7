"""Argument types of the command line: numbers checked by the parser, before any work starts.

Owns: the argparse ``type=`` functions for numeric options (seconds, rates, counts), so a bad
value is refused by the parser with the option's own name in the message ("argument
--duration: must be a number of seconds above 0, got -5") instead of by a layer below, seconds
later, with an internal parameter name. Must never: know which verb uses it, or read anything.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable


def _number(text: str, convert: Callable[[str], float], kind: str) -> float:
    try:
        value = convert(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be {kind}, got {text!r}") from None
    if isinstance(value, float) and not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"must be {kind}, got {text!r}")
    return value


def whole_number(minimum: int) -> Callable[[str], int]:
    """A whole number of at least ``minimum``."""
    kind = f"a whole number of at least {minimum}"

    def parse(text: str) -> int:
        value = int(_number(text, int, kind))
        if value < minimum:
            raise argparse.ArgumentTypeError(f"must be {kind}, got {text!r}")
        return value

    parse.__name__ = "whole number"
    return parse


#: Episodes, seeds, epochs, sets.
positive_int = whole_number(1)
#: Counts where 0 means "no limit" (the option's help says so).
non_negative_int = whole_number(0)


def real_number(kind: str, *, above_zero: bool) -> Callable[[str], float]:
    """A finite number above 0 (``above_zero``) or of 0 or more; ``kind`` is what the error
    says was expected."""

    def parse(text: str) -> float:
        value = _number(text, float, kind)
        if value < 0 or (above_zero and value == 0):
            raise argparse.ArgumentTypeError(f"must be {kind}, got {text!r}")
        return value

    parse.__name__ = "number"
    return parse


#: Durations (episode time, run time, hand-over time).
positive_seconds = real_number("a number of seconds above 0", above_zero=True)
#: Durations that may be zero (the reset time between episodes).
non_negative_seconds = real_number("a number of seconds, 0 or more", above_zero=False)
#: Thresholds.
positive_float = real_number("a number above 0", above_zero=True)
#: A tolerance that may be zero.
non_negative_float = real_number("a number, 0 or more", above_zero=False)


def rate_hz(limit_hz: float) -> Callable[[str], float]:
    """A control rate above 0 and at most ``limit_hz`` (the serial line's limit)."""

    def parse(text: str) -> float:
        kind = f"a rate in Hz above 0 and at most {limit_hz:g}"
        value = _number(text, float, kind)
        if not 0 < value <= limit_hz:
            raise argparse.ArgumentTypeError(f"must be {kind} (the serial line's limit), got {text!r}")
        return value

    parse.__name__ = "rate"
    return parse
