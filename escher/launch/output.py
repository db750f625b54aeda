"""The log multiplexer: every child's output, prefixed and aligned, plus per-service files.

Like ``docker compose up``: ``plant   | text``, names padded to the longest one, a colour
per service when the output is a terminal (and ``NO_COLOR`` is unset). Each line also goes
to ``<state dir>/logs/<service>.log`` so ``escher logs`` works for detached stacks.
"""

from __future__ import annotations

import os
import sys
import threading
from collections.abc import Iterable
from pathlib import Path
from typing import IO, BinaryIO

_COLOURS = ("36", "33", "32", "35", "34", "96", "93", "92", "95", "94")


class LogMux:
    """Serialises lines from many reader threads onto one stream and into log files."""

    def __init__(self, names: Iterable[str], log_dir: Path, stream: IO[str] | None = None,
                 colour: bool | None = None) -> None:
        self._names = list(names)
        self._width = max((len(n) for n in self._names), default=0)
        self._stream = stream if stream is not None else sys.stdout
        if colour is None:
            colour = self._stream.isatty() and "NO_COLOR" not in os.environ
        self._colour = colour
        self._lock = threading.Lock()
        log_dir.mkdir(parents=True, exist_ok=True)
        self._files = {n: open(log_dir / f"{n}.log", "w", encoding="utf-8")  # noqa: SIM115
                       for n in self._names}

    def _prefix(self, name: str) -> str:
        text = f"{name:<{self._width}} | "
        if not self._colour:
            return text
        code = _COLOURS[self._names.index(name) % len(_COLOURS)] if name in self._names else "0"
        return f"\033[{code}m{text}\033[0m"

    def line(self, service: str, text: str) -> None:
        """One line of a child's output."""
        with self._lock:
            self._stream.write(f"{self._prefix(service)}{text}\n")
            self._stream.flush()
            fh = self._files.get(service)
            if fh is not None:
                fh.write(text + "\n")
                fh.flush()

    def event(self, text: str) -> None:
        """A launcher message (``plant exited with code 1``), unprefixed, as compose does."""
        with self._lock:
            self._stream.write(f"{text}\n")
            self._stream.flush()

    def pump(self, service: str, pipe: BinaryIO) -> None:
        """Copy ``pipe`` line by line until EOF (run on a reader thread per process)."""
        with pipe:
            for raw in iter(pipe.readline, b""):
                self.line(service, raw.decode("utf-8", errors="replace").rstrip("\r\n"))

    def close(self) -> None:
        with self._lock:
            for fh in self._files.values():
                fh.close()
            self._files.clear()


def tail_lines(path: Path, count: int | None) -> list[str]:
    """The last ``count`` lines of a file (all of them when ``count`` is None)."""
    try:
        lines = path.read_text(encoding="utf-8", errors="replace").splitlines()
    except FileNotFoundError:
        return []
    return lines if count is None else lines[-count:] if count > 0 else []
