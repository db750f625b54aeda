"""``escher snapshot``: both eyes' foveated views as PNG files.

Offline (default) it builds the simulated head for a scenario, lets it run to ``--at``
seconds with the joints at rest, and writes what each eye sees. ``--live`` takes the
next frame of each eye from a running head instead.
"""

from __future__ import annotations

import threading
from pathlib import Path
from typing import TYPE_CHECKING

import cv2
import numpy as np

from escher.schemas import codec
from escher.schemas.messages import EYES, Frame

if TYPE_CHECKING:
    from .stimuli import Scenario


def offline(scenario: Scenario, at: float) -> dict[str, np.ndarray]:
    from .driver import SimDriver  # (the simulator, which prints a line as it loads: not for --live)

    driver = SimDriver(scenario)
    try:
        driver.advance_to(at)
        return driver.grab()
    finally:
        driver.close()


def live(bus, head: str, timeout: float = 10.0) -> dict[str, np.ndarray]:
    """The next frame of each eye of a running head (raises TimeoutError if none comes)."""
    images: dict[str, np.ndarray] = {}
    done = threading.Event()

    def on_frame(key: str, payload: bytes) -> None:
        frame = codec.decode(payload, Frame)
        shape = (frame.height, frame.step) if frame.channels == 1 else (frame.height, frame.step // 3, 3)
        images.setdefault(frame.eye, np.frombuffer(frame.data, np.uint8).reshape(shape)[:, : frame.width])
        if len(images) == len(EYES):
            done.set()

    handle = bus.subscribe(f"escher/{head}/plant/camera/*", on_frame)
    try:
        if not done.wait(timeout):
            raise TimeoutError(f"no frames from both eyes of head {head!r} within {timeout} s")
    finally:
        handle.undeclare()
    return images


def write(images: dict[str, np.ndarray], out: Path) -> list[Path]:
    """One PNG per eye plus both side by side, with the fovea's 2.5° circle marked."""
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for eye, img in images.items():
        path = out / f"{eye}.png"
        cv2.imwrite(str(path), img)
        paths.append(path)
    marked = []
    for eye in EYES:
        view = cv2.cvtColor(images[eye], cv2.COLOR_GRAY2BGR)
        h, w = view.shape[:2]
        cv2.circle(view, (w // 2, h // 2), 44, (0, 200, 255), 1, cv2.LINE_AA)  # r(2.5°) ≈ 44 px
        cv2.circle(view, (w // 2, h // 2), 140, (0, 160, 0), 1, cv2.LINE_AA)  # r(20°) = 140 px
        cv2.putText(view, eye, (8, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (0, 200, 255), 1, cv2.LINE_AA)
        marked.append(view)
    both = out / "both.png"
    cv2.imwrite(str(both), np.hstack(marked))
    return [*paths, both]
