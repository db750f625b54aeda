"""argparse value types: a bad value gets one line saying what was expected."""

from __future__ import annotations

import argparse
import os
import tempfile
from collections.abc import Callable
from pathlib import Path

from escher.errors import EscherError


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


def output_folder(path: Path, what: str = "output folder") -> Path:
    """Make sure ``path`` is a folder one can write in, creating it (and its parents) if
    needed; else :class:`EscherError` with one line saying why. Called before the work, so
    that a long run never ends on a path it could not write."""
    if path.exists() and not path.is_dir():
        raise EscherError(f"{what} {path} is a file, not a folder")
    try:
        path.mkdir(parents=True, exist_ok=True)
        tempfile.TemporaryFile(dir=path).close()
    except OSError as exc:
        raise EscherError(f"cannot write in {what} {path}: {exc.strerror or exc}") from None
    return path


def output_file(path: Path, what: str = "output file") -> Path:
    """Make sure a file can be written at ``path`` (its folder created if needed); else
    :class:`EscherError` with one line saying why (a folder given for a file, a folder that
    cannot be made or written in)."""
    if path.is_dir():
        raise EscherError(f"{what} {path} is a folder; give a file name, such as {path / 'out'}")
    folder = path.parent
    if folder.exists() and not folder.is_dir():
        raise EscherError(f"cannot write {what} {path}: {folder} is a file, not a folder")
    try:
        folder.mkdir(parents=True, exist_ok=True)
        tempfile.TemporaryFile(dir=folder).close()
    except OSError as exc:
        raise EscherError(f"cannot write {what} {path}: {exc.strerror or exc}") from None
    if path.exists() and not os.access(path, os.W_OK):
        raise EscherError(f"cannot write {what} {path}: permission denied")
    return path
