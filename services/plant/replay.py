"""A fake head for the driver seam: a recording's camera images, ideal servos.

:class:`ReplayDriver` is the worked example of a driver that is not the simulator. It
shows what :mod:`.driver` asks of a head, and lets the whole pipeline (plant, vision,
controllers, memory, recorder, Foxglove) run with no simulation and no hardware:

- ``grab()`` gives, for each eye, the newest image the recording holds at the driver's
  time (the recording loops: a fake head can run for as long as asked);
- the four joints are ideal servos with the head description's ranges, speeds and
  watchdog: a position command is reached as fast as the joint's speed allows, a velocity
  command is followed, a joint left without commands for ``watchdog_s`` is held;
- ``truth()`` is ``None``, as on a real head: the images are what the recorded head saw,
  and they do not answer this head's motion. A closed loop on a replay exercises the
  services; it measures nothing about gaze.

The recording is named by ``ESCHER_REPLAY`` (a path to an MCAP file holding
``plant/camera/*``), else the committed sample::

    ESCHER_REPLAY=run.mcap escher run plant --driver escher.services.plant.replay:driver --check-driver
"""

from __future__ import annotations

import base64
import bisect
import json
import math
import os
from pathlib import Path

import numpy as np

from escher.errors import ConfigError
from escher.schemas.messages import EYES, JOINTS, Frame, GroundTruth, JointReading
from escher.services.optics.description import HeadDescription
from escher.services.optics.kinematics import HeadConfig, JointLimits

from .stimuli import Scenario

SAMPLE = Path(__file__).resolve().parents[2] / "recordings" / "sample" / "sample.mcap"
ENV = "ESCHER_REPLAY"


def recorded_images(path: Path) -> dict[str, tuple[list[float], list[np.ndarray]]]:
    """Each eye's recorded camera images, as (times from the first image, mono8 images).

    Read with the mcap package itself: the recorder writes a frame as a ``foxglove.RawImage``
    on ``.../plant/camera/<eye>`` and its header (an ``escher.Frame``, with the time) on
    ``.../header``, both with one sequence number."""
    from mcap.exceptions import McapError
    from mcap.reader import make_reader

    images: dict[tuple[str, int], bytes] = {}
    headers: dict[tuple[str, int], bytes] = {}
    try:
        with path.open("rb") as f:
            for _, channel, message in make_reader(f).iter_messages():
                for which in EYES:
                    if channel.topic.endswith(f"/plant/camera/{which}"):
                        images[(which, message.sequence)] = message.data
                    elif channel.topic.endswith(f"/plant/camera/{which}/header"):
                        headers[(which, message.sequence)] = message.data
    except (McapError, EOFError, ValueError, OSError) as exc:
        raise ConfigError(f"{path}: not a readable MCAP recording ({exc})") from None
    frames: dict[str, list[tuple[float, np.ndarray]]] = {e: [] for e in EYES}
    for (side, number), data in images.items():
        if (side, number) not in headers:
            continue
        frame = Frame.model_validate_json(headers[(side, number)])
        raw = json.loads(data)
        if raw.get("encoding") != "mono8":
            raise ConfigError(f"{path}: the {side} camera is {raw.get('encoding')}; a replayed head needs mono8")
        pixels = np.frombuffer(base64.b64decode(raw["data"]), np.uint8)
        frames[side].append((frame.t, pixels.reshape(raw["height"], raw["step"])[:, : raw["width"]].copy()))
    missing = [eye for eye in EYES if not frames[eye]]
    if missing:
        raise ConfigError(f"{path}: no plant/camera images for the {' and '.join(missing)} eye; "
                          f"record plant/camera/* to replay it")
    t0 = min(shots[0][0] for shots in frames.values())
    out: dict[str, tuple[list[float], list[np.ndarray]]] = {}
    for eye, shots in frames.items():
        shots.sort(key=lambda item: item[0])
        out[eye] = ([t - t0 for t, _ in shots], [image for _, image in shots])
    return out


class ReplayDriver:
    """Recorded images and ideal servos (see the module's doc)."""

    joints = JOINTS

    def __init__(self, path: Path, head: HeadConfig | None = None) -> None:
        self.path = Path(path)
        self.config = head or HeadConfig()
        self._images = recorded_images(self.path)
        shapes = {images[0].shape for _, images in self._images.values()}
        if len(shapes) > 1:
            raise ConfigError(f"{self.path}: the eyes' images differ in size: {sorted(shapes)}")
        self._span = max(times[-1] for times, _ in self._images.values()) + 1.0 / self.config.frame_rate_hz
        self._limits = dict(self.config.limits)
        self._time = 0.0
        self._q = {j: float(self.config.initial_q.get(j, 0.0)) for j in JOINTS}
        self._qdot = dict.fromkeys(JOINTS, 0.0)
        self._command: dict[str, tuple[str, float, float] | None] = dict.fromkeys(JOINTS)  # (kind, value, t)
        self._hold = dict(self._q)  # where a held joint is kept
        self._was_held = dict.fromkeys(JOINTS, False)

    @property
    def time(self) -> float:
        return self._time

    def limits(self) -> dict[str, JointLimits]:
        return dict(self._limits)

    def _held(self, joint: str) -> bool:
        cmd = self._command[joint]
        return cmd is None or self._time - cmd[2] > self.config.watchdog_s

    def read_joints(self) -> dict[str, JointReading]:
        return {j: JointReading(q=self._q[j], qdot=self._qdot[j], held=self._held(j)) for j in JOINTS}

    def command(self, joint: str, kind: str, value: float) -> float:
        if joint not in self._limits:
            raise ValueError(f"unknown joint {joint!r}; expected one of {JOINTS}")
        if not math.isfinite(value):
            raise ValueError(f"{joint}: a command must be finite, got {value}")
        lim = self._limits[joint]
        if kind == "position":
            value = min(max(value, lim.lower), lim.upper)
        elif kind == "velocity":
            value = min(max(value, -lim.max_speed), lim.max_speed)
        else:
            raise ValueError(f"unknown mode {kind!r} for {joint!r}; expected 'position' or 'velocity'")
        self._command[joint] = (kind, value, self._time)
        return value

    def grab(self) -> dict[str, np.ndarray]:
        at = self._time % self._span
        out = {}
        for eye, (times, images) in self._images.items():
            out[eye] = images[max(0, bisect.bisect_right(times, at) - 1)].copy()
        return out

    def advance_to(self, t: float) -> None:
        dt = t - self._time
        if not dt > 0:
            return
        for j in JOINTS:
            lim, q, cmd = self._limits[j], self._q[j], self._command[j]
            if cmd is None or self._held(j):
                if not self._was_held[j]:
                    self._hold[j] = q  # held from where it is
                goal_v = (self._hold[j] - q) / dt
            elif cmd[0] == "position":
                goal_v = (cmd[1] - q) / dt
            else:
                goal_v = cmd[1]
            v = min(max(goal_v, -lim.max_speed), lim.max_speed)
            new = min(max(q + v * dt, lim.lower), lim.upper)
            self._qdot[j], self._q[j] = (new - q) / dt, new
        self._was_held = {j: self._held(j) for j in JOINTS}
        self._time = t

    def truth(self, frame: int) -> GroundTruth | None:
        return None  # the recorded scene does not answer this head's motion

    def close(self) -> None:
        self._images = {}


def driver(scenario: Scenario, described: HeadDescription) -> ReplayDriver:
    """The plant's factory (``--driver escher.services.plant.replay:driver``): ``$ESCHER_REPLAY``
    or the committed sample, on the head description's joints."""
    path = Path(os.environ.get(ENV) or SAMPLE)
    if not path.is_file():
        raise ConfigError(f"{ENV}={path}: no such recording")
    return ReplayDriver(path, described.head)
