"""A one-joint eye behind ESCHeR's lens, with the loop delay: for tests.

A single rotation (the eye's azimuth) looks at a target moving in azimuth. The
image error is the lens curve of the angular error, so the image-to-joint gain is as
nonlinear as on the head (7.7× in the fovea against the periphery). A command
answering frame k takes effect at ``t_k + delay``; a position command is then reached
by the next frame (within the speed limit), a velocity command is held until the next
one. The controller under test never sees this module's lens.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from escher.services.fel.core import FelController, JointInput
from escher.services.optics.lens import LensModel


@dataclass
class ToyEye:
    lens: LensModel = field(default_factory=LensModel)
    fps: float = 30.0
    delay: float = 0.05
    max_speed: float = math.radians(600.0)
    limit: float = math.radians(45.0)
    substeps: int = 33
    q: float = 0.0
    qdot: float = 0.0

    def __post_init__(self) -> None:
        self._pending: list[tuple[float, str, float]] = []
        self._cmd: tuple[str, float] = ("hold", 0.0)
        self.t = 0.0

    def pixel_error(self, target: float) -> float:
        """Signed image error (px) of a target at azimuth ``target`` (rad); +x is image right."""
        d = target - self.q
        # The eye turns left for positive angles, so a target to its left is at image left.
        return -math.copysign(float(self.lens.radius(abs(d))), d)

    def visible(self, target: float) -> bool:
        return abs(target - self.q) <= self.lens.theta_max

    def submit(self, kind: str, value: float) -> None:
        self._pending.append((self.t + self.delay, kind, value))

    def advance(self) -> None:
        """Run one frame period, applying commands when due."""
        period = 1.0 / self.fps
        dt = period / self.substeps
        t_end = self.t + period
        q0 = self.q
        for i in range(self.substeps):
            now = self.t + i * dt
            while self._pending and self._pending[0][0] <= now + 1e-12:
                _, kind, value = self._pending.pop(0)
                self._cmd = (kind, value)
            kind, value = self._cmd
            if kind == "position":
                remaining = max(dt, t_end - now)
                v = (value - self.q) / remaining
            elif kind == "velocity":
                v = value
            else:
                v = 0.0
            v = max(-self.max_speed, min(self.max_speed, v))
            self.q = max(-self.limit, min(self.limit, self.q + v * dt))
        self.t = t_end
        self.qdot = (self.q - q0) / period


def run(controller: FelController, target: Callable[[float], float], frames: int,
        eye: ToyEye | None = None, targets: list[float] | None = None,
        first_gains: list[float] | None = None) -> np.ndarray:
    """Close the loop for ``frames`` frames; returns each frame's pixel error (NaN if unseen).

    ``targets``, if given, receives the target's azimuth at every frame; ``first_gains``,
    at every jump of the target, the first command's displacement over the rotation needed
    (1: the first step is exact).
    """
    eye = eye or ToyEye()
    errors = np.full(frames, np.nan)
    for k in range(frames):
        tgt = target(eye.t)
        if targets is not None:
            targets.append(tgt)
        seen = eye.visible(tgt)
        e = eye.pixel_error(tgt) if seen else 0.0
        if seen:
            errors[k] = e
        step = controller.step(JointInput(frame=k, t=eye.t, seen=seen, error=(e, 0.0),
                                          q=eye.q, qdot=eye.qdot))
        if first_gains is not None and k > 0 and tgt != target(eye.t - 1 / eye.fps) \
                and step.kind == "position" and abs(tgt - eye.q) > 1e-6:
            first_gains.append((step.value - eye.q) / (tgt - eye.q))
        eye.submit(step.kind, step.value)
        eye.advance()
    return errors


def acquisition_frames(errors: np.ndarray, targets: list[float], fovea_px: float = 44.0) -> np.ndarray:
    """Frames from each target jump until the error is inside the fovea (inf if never)."""
    tg = np.asarray(targets)
    starts = np.flatnonzero(np.diff(tg) != 0) + 1
    ends = [*starts[1:], len(tg)]
    out = []
    for s, e in zip(starts, ends, strict=True):
        inside = np.flatnonzero(np.abs(errors[s:e]) < fovea_px)
        out.append(float(inside[0]) if inside.size else math.inf)
    return np.array(out)


def jumps(seed: int, hold_s: float = 1.0, lo_deg: float = 20.0, hi_deg: float = 45.0) -> Callable[[float], float]:
    """A target that jumps every ``hold_s`` seconds, alternately left and right of the
    straight-ahead direction, so that each jump is between ``lo_deg`` and ``hi_deg``."""
    rng = np.random.default_rng(seed)
    cache: dict[int, float] = {}

    def target(t: float) -> float:
        i = int(t / hold_s + 1e-9)
        if i not in cache:
            side = 1.0 if i % 2 else -1.0
            cache[i] = side * math.radians(rng.uniform(lo_deg, hi_deg)) / 2
        return cache[i]

    return target


def smooth(seed: int, amplitude_deg: float = 20.0) -> Callable[[float], float]:
    """A target moving smoothly (a sum of three sinusoids) in azimuth."""
    rng = np.random.default_rng(seed)
    freqs = rng.uniform(0.1, 0.5, 3)
    phases = rng.uniform(0, 2 * math.pi, 3)
    amp = math.radians(amplitude_deg) / 3

    def target(t: float) -> float:
        return float(amp * np.sum(np.sin(2 * math.pi * freqs * t + phases)))

    return target



@dataclass
class PanEye:
    """Pan carrying one eye: the gaze is the sum of both joints' angles, so pan and the eye
    moving against each other change nothing in the image (the null space). Each joint is a
    :class:`ToyEye` for its servo (delay, speed limit); only their sum is seen.

    Both controllers also get the target's own image velocity (vision's self-motion-corrected
    flow: the target's motion since the last frame, through the lens where the gaze is now).
    ``error_noise_px`` and ``flow_noise_px_s`` add seeded Gaussian noise to them (the head's
    flow, against the truth, is off by about 40 px/s RMS on the pendulum)."""

    pan: ToyEye = field(default_factory=lambda: ToyEye(max_speed=math.radians(200.0), limit=math.radians(90.0)))
    eye: ToyEye = field(default_factory=ToyEye)
    error_noise_px: float = 0.0
    flow_noise_px_s: float = 0.0
    seed: int = 0

    def __post_init__(self) -> None:
        self._rng = np.random.default_rng(self.seed)
        self._last_target: float | None = None

    def _image(self, d: float) -> float:
        return -math.copysign(float(self.eye.lens.radius(abs(d))), d)

    def pixel_error(self, target: float) -> float:
        return self._image(target - self.pan.q - self.eye.q)

    def step(self, pan: FelController, eye: FelController, frame: int, target: float) -> float:
        """One frame: both controllers see the same image error and their own encoder, nothing
        of each other; returns the error (px, without the noise)."""
        gaze = self.pan.q + self.eye.q
        e = self.pixel_error(target)
        flow = 0.0
        if self._last_target is not None:
            flow = (self._image(target - gaze) - self._image(self._last_target - gaze)) * self.pan.fps
            flow += self.flow_noise_px_s * self._rng.standard_normal()
        self._last_target = target
        seen_e = e + self.error_noise_px * self._rng.standard_normal()
        for joint, ctl in ((self.pan, pan), (self.eye, eye)):
            step = ctl.step(JointInput(frame=frame, t=joint.t, seen=True, error=(seen_e, 0.0), flow=(flow, 0.0),
                                       q=joint.q, qdot=joint.qdot))
            joint.submit(step.kind, step.value)
        self.pan.advance()
        self.eye.advance()
        return e


def pendulum(amplitude_deg: float = 9.6, hz: float = 0.64) -> Callable[[float], float]:
    """The coordination run's stimulus as the head sees it: a pendulum swinging across the
    view (the plan's 0.6 m, 25° pendulum 1.5 m ahead sweeps about ±9.6° at 0.64 Hz)."""
    amp = math.radians(amplitude_deg)
    return lambda t: amp * math.sin(2 * math.pi * hz * t)


def run_pan_eye(pan: FelController, eye: FelController, target: Callable[[float], float], frames: int,
                head: PanEye | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Close pan and the eye's loops for ``frames`` frames: (pan angles, eye angles, errors px)."""
    head = head or PanEye()
    pans, eyes, errors = np.zeros(frames), np.zeros(frames), np.zeros(frames)
    for k in range(frames):
        errors[k] = head.step(pan, eye, k, target(head.pan.t))
        pans[k], eyes[k] = head.pan.q, head.eye.q
    return pans, eyes, errors
