"""The view's real ``run()`` driven over the in-memory bus: PNGs once, plot records and
images handed to the (here, fake) Foxglove server, a clear error when nothing comes."""

from __future__ import annotations

import threading
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from view_samples import diagnostics, frame, target

from escher.bus import MemoryBus
from escher.errors import EscherError
from escher.node import Node
from escher.schemas import keys
from escher.schemas.base import Message
from escher.schemas.codec import encode
from escher.services.view.core import TARGET_RGB
from escher.services.view.plots import CAMERAS_PNG, PLOTS_PNG
from escher.services.view.service import SERVICE, ViewOptions, run

HEAD = "viewtest"


def _messages(k: int = 0) -> list[tuple[str, Message]]:
    """Diagnostics and observations first, then the frames they belong to."""
    out: list[tuple[str, Message]] = [(keys.diagnostics(j), diagnostics(j, k, 0.5)) for j in ("pan", "tilt")]
    out += [(keys.target(eye), target(eye, k)) for eye in ("left", "right")]
    out += [(keys.camera(eye), frame(eye, k)) for eye in ("left", "right")]
    return out


def _publish_when_view_is_up(net: MemoryBus, messages: list[tuple[str, Message]]) -> threading.Thread:
    """Publish from another participant once the view's liveliness token appears."""
    pub = net.attach()
    up = threading.Event()
    pub.watch_liveliness(f"escher/{HEAD}/alive/{SERVICE}", lambda _k, alive: alive and up.set())

    def go() -> None:
        if up.wait(20):
            for key, msg in messages:
                pub.put(f"escher/{HEAD}/{key}", encode(msg))

    thread = threading.Thread(target=go, daemon=True)
    thread.start()
    return thread


class FakeServer:
    """Stands in for :class:`FoxgloveView`; stops the node once both eyes were shown."""

    def __init__(self, node: Node) -> None:
        self.node = node
        self.images: dict[str, np.ndarray] = {}
        self.errors: list[dict[str, Any]] = []
        self.dominance: list[dict[str, Any]] = []

    def wants_camera(self, eye: str) -> bool:
        return True

    def log_camera(self, eye: str, rgb: np.ndarray, log_ns: int) -> None:
        self.images[eye] = rgb
        if len(self.images) == 2:
            self.node.request_stop()

    def log_error(self, record: dict[str, Any], log_ns: int) -> None:
        self.errors.append(record)

    def log_dominance(self, record: dict[str, Any], log_ns: int) -> None:
        self.dominance.append(record)


def test_once_writes_both_pngs_as_soon_as_both_eyes_are_observed(tmp_path: Path) -> None:
    net = MemoryBus()
    thread = _publish_when_view_is_up(net, _messages())
    with Node(SERVICE, HEAD, net.attach()) as node:
        stats = run(node, ViewOptions(png=tmp_path, once=True, duration=60))
    thread.join(5)
    assert stats.png_writes == 1 and (stats.frames, stats.observations, stats.diagnostics) == (2, 2, 2)
    for name in (CAMERAS_PNG, PLOTS_PNG):
        assert (tmp_path / name).stat().st_size > 0


def test_records_and_marked_images_go_to_the_server() -> None:
    net = MemoryBus()
    thread = _publish_when_view_is_up(net, _messages(k=7))
    with Node(SERVICE, HEAD, net.attach()) as node:
        server = FakeServer(node)
        stats = run(node, ViewOptions(duration=60), server)  # type: ignore[arg-type]
    thread.join(5)
    assert sorted(server.images) == ["left", "right"] and stats.images_published == 2
    for img in server.images.values():
        assert np.all(np.abs(img.astype(int) - TARGET_RGB) < 40, axis=2).any()  # the target is marked
    assert sorted(r["eye"] for r in server.errors) == ["left", "right"]
    assert all(r["frame"] == 7 and r["seen"] for r in server.errors)
    assert [r["joint"] for r in server.dominance] == ["pan", "tilt"]


def test_once_with_no_frames_says_so(tmp_path: Path) -> None:
    with Node(SERVICE, HEAD, MemoryBus()) as node, pytest.raises(EscherError, match="no camera frames"):
        run(node, ViewOptions(png=tmp_path, once=True, duration=0.3))
    assert not (tmp_path / CAMERAS_PNG).exists()


def test_periodic_pngs_are_written_in_the_background_and_finished_on_exit(tmp_path: Path) -> None:
    net = MemoryBus()
    thread = _publish_when_view_is_up(net, _messages())
    with Node(SERVICE, HEAD, net.attach()) as node:
        stats = run(node, ViewOptions(png=tmp_path, every=0.2, duration=2.0))
    thread.join(5)
    assert stats.png_writes >= 1 and [p.name for p in stats.written] == [CAMERAS_PNG, PLOTS_PNG]
    assert sorted(p.name for p in tmp_path.iterdir()) == [CAMERAS_PNG, PLOTS_PNG]  # no temporary left


def test_its_schedule_is_the_nodes_timers(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Images at ``image_rate`` and PNGs every ``every`` seconds are :meth:`Node.every`
    timers (no loop of its own), and a run ends at its duration though nothing came."""
    periods: list[float] = []
    every = Node.every

    def spy(self: Node, period: float, callback) -> None:
        periods.append(period)
        every(self, period, callback)

    monkeypatch.setattr(Node, "every", spy)
    with Node(SERVICE, HEAD, MemoryBus()) as node:
        stats = run(node, ViewOptions(png=tmp_path, every=0.25, duration=0.6, image_rate=4.0),
                    FakeServer(node))  # type: ignore[arg-type]
    assert sorted(periods) == [0.25, 0.25]  # 1 / image_rate, every
    assert stats.png_writes >= 1 and not node.stopping
