"""argparse value types: a bad value gets one line saying what was expected."""

from __future__ import annotations

import argparse
from collections.abc import Callable


def _positive(kind: Callable[[str], float], what: str) -> Callable[[str], float]:
    def parse(text: str) -> float:
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}") from None
        if not value > 0:
            raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}")
        return value

    parse.__name__ = kind.__name__
    return parse


positive_float = _positive(float, "a positive number")
positive_int = _positive(int, "a positive integer")
positive_seconds = _positive(float, "a positive number of seconds")
