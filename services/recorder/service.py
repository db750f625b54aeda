"""The recorder service: every escher message on the bus into MCAP files Foxglove opens.

Subscribes to absolute key expressions (default ``escher/**``: one recorder per
deployment) and writes each valid payload through :class:`~.core.Recorder` (layout in
:mod:`.mcapio`). Zenoh callbacks only stamp the receive time and hand the payload to
the node's spin thread, which decodes, compresses and writes, so disk I/O never stalls
the network. Finished chunks reach the OS at once and the open chunk is closed every
``--flush-interval`` seconds, so a SIGKILL loses at most that much; SIGTERM/SIGINT or
the end of ``--duration``/``--count`` finish the file (index and summary).
"""

from __future__ import annotations

import argparse
import time
from datetime import datetime
from pathlib import Path

from escher.errors import ConfigError
from escher.argtypes import positive_float, positive_int
from escher.node import Node

from .core import DEFAULT_CHUNK, Recorder, RecorderSettings


def default_output() -> Path:
    return Path("recordings") / datetime.now().strftime("escher_%Y%m%d_%H%M%S.mcap")


def add_arguments(parser: argparse.ArgumentParser, *, keys_flag: bool = True) -> None:
    parser.add_argument("-o", "--output", type=Path,
                        help="output file (default recordings/escher_<date>_<time>.mcap); with "
                             "rotation the files are <stem>_000.mcap, <stem>_001.mcap, ...")
    if keys_flag:
        parser.add_argument("--keys", nargs="+", metavar="KEYEXPR", default=None,
                            help="absolute key expressions to record (default escher/**)")
    parser.add_argument("--max-bytes", type=positive_int, help="rotate after a file reaches N bytes")
    parser.add_argument("--max-seconds", type=positive_float,
                        help="rotate after a file spans S seconds of recorded (message) time")
    parser.add_argument("--chunk-size", type=positive_int, default=DEFAULT_CHUNK,
                        help=f"uncompressed bytes per MCAP chunk (default {DEFAULT_CHUNK})")
    parser.add_argument("--flush-interval", type=float, default=1.0,
                        help="close the open chunk every S wall seconds (0: only when full; default 1)")
    parser.add_argument("--epoch", type=float,
                        help="log-time epoch, Unix s (default: wall clock at the first message minus its t)")
    parser.add_argument("--image-every", type=positive_int, default=1, metavar="N",
                        help="keep only camera frames whose index is a multiple of N (default 1: all)")
    parser.add_argument("--duration", type=positive_float, help="stop after S wall seconds")
    parser.add_argument("--count", type=positive_int, help="stop after N recorded messages")
    parser.add_argument("--name", default="recorder", help="service name (default recorder)")


def service_name(args: argparse.Namespace) -> str:
    return args.name


def settings_from_args(args: argparse.Namespace) -> RecorderSettings:
    keys = tuple(args.keys or ("escher/**",))
    for expr in keys:
        if not expr or expr.startswith("/") or expr.endswith("/") or "//" in expr:
            raise ConfigError(f"key expression {expr!r} is malformed (for example escher/head/**)")
    return RecorderSettings(
        output=args.output or default_output(),
        keys=keys,
        max_bytes=args.max_bytes,
        max_seconds=args.max_seconds,
        chunk_size=args.chunk_size,
        image_every=args.image_every,
        epoch_ns=None if args.epoch is None else round(args.epoch * 1e9),
    )


def run(node: Node, args: argparse.Namespace) -> int:
    recorder = Recorder(settings_from_args(args))
    last_warning = [0.0]

    def handle(key: str, payload: bytes, wall_ns: int) -> None:
        gaps = recorder.gaps[key]
        if recorder.add(key, payload, wall_ns):
            node.stats.received[key] += 1
            if recorder.gaps[key] != gaps:
                node.log.warning("lost upstream: %s", recorder.last_gap)
            return
        node.stats.dropped[key] += 1
        now = time.monotonic()
        if now - last_warning[0] >= 1.0:  # at most one warning a second, with the total
            last_warning[0] = now
            node.log.warning("dropped %s (%d dropped so far)", recorder.last_drop,
                             sum(recorder.dropped.values()))

    def on_sample(key: str, payload: bytes) -> None:
        wall_ns = time.time_ns()  # the Zenoh thread only stamps and hands over
        node.post(lambda: handle(key, payload, wall_ns))

    def get_config():
        return "recording", {
            "messages": recorder.messages, "dropped": sum(recorder.dropped.values()),
            "gaps": sum(recorder.gaps.values()),
            "files": len(recorder.files), "file": str(recorder.current or ""),
        }

    def set_config(mode, params):
        raise ValueError("the recorder's settings are fixed at start (its flags)")

    # Not named ``handles``: the loop below must not rebind ``handle``, which the posts
    # still queued at stop call.
    subscriptions = [node.bus.subscribe(expr, on_sample) for expr in recorder.settings.keys]
    node.serve_config(get_config, set_config)
    node.ready()
    node.log.info("recording %s to %s", " ".join(recorder.settings.keys), recorder.next_path)
    try:
        _spin(node, args, recorder)
    finally:
        for subscription in subscriptions:
            subscription.undeclare()
        _drain(node)
        files = recorder.close()
    node.log.info("wrote %d messages to %s; dropped %d invalid; %d lost upstream", recorder.messages,
                  ", ".join(map(str, files)) or "no file (nothing received)",
                  sum(recorder.dropped.values()), sum(recorder.gaps.values()))
    return 0


def _spin(node: Node, args: argparse.Namespace, recorder: Recorder) -> None:
    start = time.monotonic()
    flush = args.flush_interval if args.flush_interval and args.flush_interval > 0 else None
    next_flush = start + (flush or 0.0)
    done = (lambda: recorder.messages >= args.count) if args.count else None
    while not node.stopping:
        now = time.monotonic()
        step = 0.5 if flush is None else max(0.0, next_flush - now)
        if args.duration is not None:
            left = start + args.duration - now
            if left <= 0:
                return
            step = min(step, left)
        if node.spin(done, timeout=max(step, 0.001)) and done is not None:
            return
        if flush is not None and time.monotonic() >= next_flush:
            recorder.flush()
            next_flush = time.monotonic() + flush


def _drain(node: Node, budget: float = 2.0) -> None:
    """Write what is already queued (stop came with messages in the inbox)."""
    deadline = time.monotonic() + budget
    while time.monotonic() < deadline:
        if not node.spin_once(0) and not node.spin_once(0.05):
            return
