"""The recorder's loop on Node.every: --duration stops it, --count stops it, and
--flush-interval flushes while it runs (on the in-memory bus, no Zenoh)."""

from __future__ import annotations

import argparse
import threading
from pathlib import Path

from escher.bus import MemoryBus
from escher.node import Node
from escher.schemas import codec
from escher.schemas.messages import Clock
from escher.services.recorder import service
from escher.services.recorder.read import Report, read_messages


def _start(tmp_path: Path, *flags: str) -> tuple[MemoryBus, threading.Thread, Path]:
    parser = argparse.ArgumentParser()
    service.add_arguments(parser)
    out = tmp_path / "r.mcap"
    args = parser.parse_args(["-o", str(out), "--keys", "escher/t/**", "--no-history", *flags])
    net = MemoryBus()
    node = Node("recorder", "t", net.attach())
    thread = threading.Thread(target=lambda: (service.run(node, args), node.close()), daemon=True)
    thread.start()
    return net, thread, out


def _frames(out: Path) -> tuple[bool, list[int]]:
    report = Report(out)
    frames = [codec.decode(r.payload, Clock).frame for r in read_messages(out, report)]
    return report.complete, frames


def _clock(frame: int) -> bytes:
    return codec.encode(Clock(t=frame / 30, frame=frame, clock="lockstep", period=1 / 30, wall=0.0))


def test_a_duration_stops_the_recorder_and_the_file_is_complete(tmp_path):
    net, thread, out = _start(tmp_path, "--duration", "0.3")
    while not net.alive("escher/t/alive/recorder") and thread.is_alive():
        thread.join(0.01)
    net.put("escher/t/clock", _clock(0))
    thread.join(60)
    assert not thread.is_alive(), "--duration did not stop the recorder"
    assert _frames(out) == (True, [0])


def test_a_count_stops_the_recorder(tmp_path):
    net, thread, out = _start(tmp_path, "--count", "3", "--flush-interval", "0.05")
    while not net.alive("escher/t/alive/recorder") and thread.is_alive():
        thread.join(0.01)
    for frame in range(3):
        net.put("escher/t/clock", _clock(frame))
    thread.join(60)
    assert not thread.is_alive(), "--count did not stop the recorder"
    assert _frames(out) == (True, [0, 1, 2])
