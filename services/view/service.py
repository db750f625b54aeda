"""The view's adapter: subscribe on a node, feed the core, publish and write on a schedule.

Subscriptions (under ``escher/<head>/``): both cameras *latest only* (the view wants
the newest image, never a backlog), every eye's target observation and every joint's
diagnostics (all of them: they are small and the plots want every point).

Schedule, on the node's spin thread (so the core needs no lock), its periods as the
node's timers (:meth:`escher.node.Node.every`):

* plot records go to the Foxglove server as their messages arrive;
* marked camera views are drawn and published at most ``image_rate`` times a second,
  only for eyes a client is subscribed to, and only when something new arrived;
* PNGs are written every ``every`` seconds by a worker thread (a snapshot of the
  panels is handed over, so plotting never stalls the loop), or, with ``once``,
  directly as soon as both eyes have a frame and an observation of it (at the
  deadline, whatever has arrived).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path

from escher.errors import ConfigError, EscherError
from escher.node import Node
from escher.schemas import keys
from escher.schemas.messages import EYES, FelDiagnostics, Frame, TargetObservation

from .core import ViewCore, dominance_record, error_record
from .live import FoxgloveView
from .plots import BackgroundWriter, write_pngs

log = logging.getLogger(__name__)

SERVICE = "view"
ONCE_TIMEOUT = 15.0  # s: how long --once waits for frames when --duration is not given


@dataclass(frozen=True)
class ViewOptions:
    """What one ``escher view`` does; validated on construction (raises ConfigError)."""

    png: Path | None = None
    every: float = 1.0
    once: bool = False
    duration: float | None = None
    window: float = 10.0
    image_rate: float = 10.0

    def __post_init__(self) -> None:
        for name in ("every", "window", "image_rate"):
            value = getattr(self, name)
            if not value > 0:
                raise ConfigError(f"--{name.replace('_', '-')} must be a positive number, got {value!r}")
        if self.duration is not None and not self.duration > 0:
            raise ConfigError(f"--duration must be a positive number of seconds, got {self.duration!r}")
        if self.once and self.png is None:
            raise ConfigError("--once writes PNGs and needs --png DIR")

    @property
    def deadline_after(self) -> float | None:
        """Seconds the run may last (``None``: until stopped)."""
        if self.duration is not None:
            return self.duration
        return ONCE_TIMEOUT if self.once else None


@dataclass
class ViewStats:
    """What a run did, for the command line's summary and for tests."""

    frames: int = 0
    observations: int = 0
    diagnostics: int = 0
    images_published: int = 0
    png_writes: int = 0
    written: list[Path] = field(default_factory=list)


def run(node: Node, options: ViewOptions, server: FoxgloveView | None = None) -> ViewStats:
    """Watch the node's head until stopped, the duration ends, or (``once``) PNGs are out.

    ``server`` is an already started :class:`FoxgloveView` (or None for PNG only); the
    caller owns it and the node. Raises :class:`EscherError` if ``once`` ends with no
    camera frame at all.
    """
    core = ViewCore(window=options.window)
    stats = ViewStats()

    def on_frame(frame: Frame) -> None:
        core.on_frame(frame)
        stats.frames += 1

    def on_target(obs: TargetObservation) -> None:
        core.on_target(obs)
        stats.observations += 1
        if server is not None:
            server.log_error(error_record(obs), core.time.log_ns(obs.t))

    def on_diagnostics(diag: FelDiagnostics) -> None:
        core.on_diagnostics(diag)
        stats.diagnostics += 1
        if server is not None:
            server.log_dominance(dominance_record(diag), core.time.log_ns(diag.t))

    for eye in EYES:
        node.subscribe(keys.camera(eye), Frame, on_frame, latest_only=True)
    node.subscribe(keys.target("*"), TargetObservation, on_target)
    node.subscribe(keys.diagnostics("*"), FelDiagnostics, on_diagnostics)
    node.ready()

    def write_once() -> None:
        assert options.png is not None
        stats.written = write_pngs(core, options.png)
        stats.png_writes += 1

    shown: dict[str, tuple[int, int | None]] = {}

    def publish_cameras() -> None:
        assert server is not None
        for eye in EYES:
            frame, obs = core.paired(eye)
            if frame is None or not server.wants_camera(eye):
                continue
            ident = (frame.frame, None if obs is None else obs.frame)
            if shown.get(eye) == ident:
                continue
            shown[eye] = ident
            panel = core.panel(eye)
            if panel is not None:
                server.log_camera(eye, panel, core.time.log_ns(frame.t))
                stats.images_published += 1

    span = options.deadline_after
    writer = BackgroundWriter(options.png) if options.png is not None and not options.once else None
    if server is not None:
        node.every(1.0 / options.image_rate, publish_cameras)
    if writer is not None:
        def submit() -> None:
            assert writer is not None
            writer.submit(core)

        node.every(options.every, submit)
    try:
        if node.spin(until=core.has_observed if options.once else None, timeout=span) and options.once:
            write_once()
            return stats
    finally:
        if writer is not None:
            writer.close()
            stats.png_writes, stats.written = writer.writes, writer.last
    if options.once:
        if not any(core.frames[eye] for eye in EYES):
            raise EscherError(f"no camera frames on {node.key('plant/camera/*')} within {span:g} s "
                              "(is the head running, with this --head and --connect?)")
        log.warning("wrote the PNGs with what arrived in %g s (not every eye had a frame and an observation)", span)
        write_once()
    return stats
