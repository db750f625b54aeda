"""The Foxglove side, checked with a Foxglove-protocol WebSocket client: the server
starts on a free port, advertises every channel with its schema, delivers messages,
stops cleanly; and ``escher view`` against a router serves marked images and writes PNGs."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import threading
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np
import pytest
from escher_support import Router, free_port, wait_for_token
from view_samples import diagnostics, frame, target

from escher.errors import EscherError
from escher.schemas import keys
from escher.schemas.codec import encode
from escher.services.view.live import FoxgloveView
from escher.services.view.plots import CAMERAS_PNG, PLOTS_PNG

pytest.importorskip("websockets")
from ws_client import watch

EXPECTED = {
    **{f"/view/camera/{e}": ("protobuf", "foxglove.CompressedImage") for e in ("left", "right")},
    **{f"/view/error/{e}": ("json", "escher.view.VisualError") for e in ("left", "right")},
    **{f"/view/dominance/{j}": ("json", "escher.view.Dominance")
       for j in ("pan", "tilt", "vergence_left", "vergence_right")},
}


def _log_until(done: threading.Event, log: Callable[[], None]) -> None:
    """Keep logging until the client thread has what it wants (it subscribes on its own time)."""
    while not done.wait(0.05):
        log()


def test_server_advertises_every_channel_and_delivers_plot_records() -> None:
    with FoxgloveView("t", port=0) as server:
        assert server.port > 0 and server.url == f"ws://127.0.0.1:{server.port}"
        assert sorted(server.topics()) == sorted(EXPECTED)
        result: dict = {}
        done = threading.Event()

        def client() -> None:
            result["out"] = watch(server.url, ["/view/error/left"], timeout=30)
            done.set()

        thread = threading.Thread(target=client)
        thread.start()
        record = {"t": 1.5, "frame": 45, "eye": "left", "seen": True, "x": 3.0, "y": -4.0, "norm": 5.0}
        _log_until(done, lambda: server.log_error(record, 123_456_789))
        thread.join()
    channels, got = result["out"]
    assert {t: (c["encoding"], c["schemaName"]) for t, c in channels.items()} == EXPECTED
    schema = json.loads(channels["/view/error/left"]["schema"])
    assert schema["type"] == "object" and "x" in schema["properties"]
    log_ns, payload = got["/view/error/left"][0]
    assert log_ns == 123_456_789 and json.loads(payload) == record


def test_server_stops_cleanly_and_frees_its_port() -> None:
    server = FoxgloveView("t", port=0)
    port = server.port
    channels, _ = watch(server.url, timeout=30)
    assert set(channels) == set(EXPECTED)
    server.stop()
    server.stop()  # idempotent
    with pytest.raises(ConnectionRefusedError):  # nobody listens any more
        socket.create_connection(("127.0.0.1", port), timeout=5).close()
    with FoxgloveView("t", port=port) as again:  # and a new view can take the same port at once
        assert again.port == port


def test_a_port_in_use_is_a_one_line_error() -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        with pytest.raises(EscherError, match="cannot serve the Foxglove view"):
            FoxgloveView("t", port=s.getsockname()[1])


def _publish_forever(router: Router, stop: threading.Event) -> threading.Thread:
    """Publish a head's worth of synthetic messages on the router until ``stop``."""
    def go() -> None:
        bus = router.client()
        try:
            k = 0
            while not stop.is_set():
                prefix = f"escher/{router.head}/"
                for eye in ("left", "right"):
                    bus.put(prefix + keys.camera(eye), encode(frame(eye, k)))
                    bus.put(prefix + keys.target(eye), encode(target(eye, k, centroid=(200.0 + k % 50, 150.0))))
                for joint in ("pan", "tilt"):
                    bus.put(prefix + keys.diagnostics(joint), encode(diagnostics(joint, k, 0.3)))
                k += 1
                stop.wait(0.05)
        finally:
            bus.close()

    thread = threading.Thread(target=go, daemon=True)
    thread.start()
    return thread


def _view(router: Router, *args: str) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "escher.cli", "view", "--head", router.head,
         "--connect", router.endpoint, *args],
        env=router.env(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, start_new_session=True,
    )


def _stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()


def test_png_once_against_a_router_writes_non_empty_pngs(router: Router, tmp_path: Path) -> None:
    stop = threading.Event()
    publisher = _publish_forever(router, stop)
    proc = _view(router, "--png", str(tmp_path), "--once", "--duration", "60")
    try:
        out, _ = proc.communicate(timeout=90)
    finally:
        stop.set()
        _stop(proc)
        publisher.join(5)
    assert proc.returncode == 0, out.decode(errors="replace")
    cameras = cv2.imread(str(tmp_path / CAMERAS_PNG))
    assert cameras is not None and cameras.shape == (480, 964, 3)
    assert (tmp_path / PLOTS_PNG).stat().st_size > 0
    assert str(tmp_path / CAMERAS_PNG) in out.decode()


def test_live_view_serves_marked_images_and_plots_to_a_foxglove_client(router: Router) -> None:
    port = free_port()
    stop = threading.Event()
    publisher = _publish_forever(router, stop)
    proc = _view(router, "--port", str(port), "--duration", "120")
    try:
        bus = router.client()
        try:
            assert wait_for_token(bus, f"escher/{router.head}/alive/view", timeout=60), "view did not come up"
        finally:
            bus.close()
        topics = ["/view/camera/left", "/view/error/right", "/view/dominance/pan"]
        channels, got = watch(f"ws://127.0.0.1:{port}", topics, timeout=60)
        assert set(EXPECTED) <= set(channels)
        assert all(got[t] for t in topics), {t: len(v) for t, v in got.items()}
        _, image = got["/view/camera/left"][0]
        jpeg = image[image.index(b"\xff\xd8\xff"):]  # the JPEG inside the CompressedImage protobuf
        decoded = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR)
        assert decoded is not None and decoded.shape == (480, 480, 3)
        assert json.loads(got["/view/error/right"][0][1])["seen"] is True
        assert json.loads(got["/view/dominance/pan"][0][1])["dominance"] == pytest.approx(0.3)
        os.killpg(proc.pid, signal.SIGTERM)
        out, _ = proc.communicate(timeout=30)
        assert proc.returncode == 0, out.decode(errors="replace")
    finally:
        stop.set()
        _stop(proc)
        publisher.join(5)
