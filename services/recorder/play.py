"""Replay recordings onto the bus with their recorded timing, scaled by a rate.

Messages go out in file order (the order the recorder received them), each at
``start + (log_time - first_log_time) / rate`` on the monotonic clock: a fixed
schedule, so sleeping late for one message does not delay all the following ones
(cumulative sleeps drift). Payloads are republished byte for byte, Frames rebuilt from
their image and header. Reading goes through :mod:`.read`, so a truncated or damaged
file plays up to where it can be read and the returned reports say where and why it
stopped.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from escher.errors import ConfigError

from .read import Report, check_magic, read_messages

Publish = Callable[[str, bytes], None]


@dataclass(frozen=True)
class PlaySettings:
    """How to replay: ``rate`` scales time (2 = twice as fast); ``fast`` ignores timing."""

    rate: float = 1.0
    loop: bool = False
    keys: tuple[str, ...] | None = None
    fast: bool = False
    head: str | None = None  # republish under escher/<head>/ instead of the recorded head

    def __post_init__(self) -> None:
        if not self.rate > 0:
            raise ConfigError(f"rate must be positive, got {self.rate}")


@dataclass
class PlayResult:
    """What was played, and per file what reading found."""

    published: int = 0
    loops: int = 0
    reports: list[Report] = field(default_factory=list)

    @property
    def clean(self) -> bool:
        return all(r.complete and not r.problems for r in self.reports)


def remap(key: str, head: str | None) -> str:
    """``escher/<old>/rest`` -> ``escher/<head>/rest`` (other keys unchanged)."""
    if head is None:
        return key
    parts = key.split("/", 2)
    if len(parts) < 3:
        return key
    return f"{parts[0]}/{head}/{parts[2]}"


def play(paths: Sequence[Path], publish: Publish, settings: PlaySettings = PlaySettings(),
         stop: threading.Event | None = None,
         clock: Callable[[], float] = time.monotonic) -> PlayResult:
    """Publish every readable message of ``paths`` (in order); loop if asked, until ``stop``."""
    for path in paths:
        check_magic(path)  # refuse a non-MCAP file before publishing anything
    stop = stop or threading.Event()
    result = PlayResult()
    while not stop.is_set():
        reports = [Report(path) for path in paths]
        result.reports = reports
        _play_once(paths, reports, publish, settings, stop, clock, result)
        result.loops += 1
        if not settings.loop or result.published == 0:
            break
    return result


def _play_once(paths: Sequence[Path], reports: Iterable[Report], publish: Publish,
               settings: PlaySettings, stop: threading.Event, clock: Callable[[], float],
               result: PlayResult) -> None:
    first: int | None = None
    start = 0.0
    for path, report in zip(paths, reports, strict=True):
        for message in read_messages(path, report, settings.keys):
            if stop.is_set():
                return
            if not settings.fast:
                if first is None:
                    first, start = message.log_time, clock()
                due = start + (message.log_time - first) / 1e9 / settings.rate
                delay = due - clock()
                if delay > 0 and stop.wait(delay):
                    return
            publish(remap(message.key, settings.head), message.payload)
            result.published += 1
