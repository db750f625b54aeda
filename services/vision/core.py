"""Vision's pure core: one eye's frames in, target observations out (no Zenoh).

Per frame, :class:`VisionCore` finds the target (:mod:`.target`: brightest blob,
intensity-weighted sub-pixel centroid, error from the image centre) and, against the
eye's previous frame, the eye's rotation from the static background's Lucas–Kanade
flow (:mod:`.egomotion`). It reports, in pixels and pixels per second:

- ``error``: centroid minus the lens's optical centre ((W−1)/2, (H−1)/2), the signal
  of position control;
- ``target_flow``: the target's own image velocity: its centroid displacement minus
  the displacement the eye's rotation gives a world-fixed point at its previous
  position, over the frames' time difference (the signal of velocity control);
- ``ego_flow``: the self-motion flow predicted at the image centre;
- ``features`` tracked and the fit's ``inlier_ratio``.

**Vision uses the lens curve** (``escher.services.optics.lens.LensModel``) as the
optics' datasheet, to turn tracked features into rays and to predict self-motion
flow through the nonlinear lens, and for ``error_deg``, which is for display and
scoring only. The learning side never sees the lens: it gets pixels.

Flows are zero when they cannot be measured: on an eye's first frame, after a gap
longer than ``max_dt``, shorter than ``min_dt`` (frames closer than any camera takes
them: dividing by that gap gives nonsense) or a clock that went backwards (the flow
state is reset), and ``target_flow`` when the target was not seen in both frames; a
flow is clipped to what a message can carry (``MAX_FLOW``). When the rotation fit
fails (fewer than ``min_inliers`` features agree), ``inlier_ratio`` is 0 and
``target_flow`` is the uncorrected centroid velocity. Background is taken to be at
infinity: the parallax of a near target while the eye translates (the eyes sit off
the pan axis) is not removed.

A frame this core cannot use (wrong eye, empty, buffer and header disagree, wrong
size, unknown encoding) raises :class:`BadFrame` (a ``ValueError``, which the node
runtime counts and logs as a drop) and leaves the state as it was, so the next good
frame is processed normally.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from escher.params import updated
from escher.schemas.messages import EYES, MAX_FLOW, Frame, Scalar, TargetObservation
from escher.services.optics.lens import LensModel
from escher.services.vision.egomotion import FlowTracker, ego_displacement
from escher.services.vision.target import Blob, find_target


class BadFrame(ValueError):
    """A frame vision cannot process; ``reason`` is a short key for counting."""

    def __init__(self, reason: str, message: str) -> None:
        super().__init__(message)
        self.reason = reason


class VisionConfig(BaseModel):
    """Vision's parameters (all settable through the config queryable, see :meth:`params`)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    width: int = Field(480, gt=0, le=8192, description="expected frame width, px (the lens's)")
    height: int = Field(480, gt=0, le=8192, description="expected frame height, px")
    threshold: int = Field(200, ge=1, le=255, description="least grey value of a target pixel")
    soft: float = Field(30.0, ge=0, le=255, description="centroid weight = grey - (threshold - soft)")
    min_area: int = Field(1, ge=1, description="fewest pixels of a target blob")
    search_window: int = Field(16, ge=2, le=512, description="first half-size of the blob window, px")
    fovea_rings: int = Field(3, ge=0, le=16, description="rings of feature slots in the fovea")
    fovea_per_ring: int = Field(8, ge=3, le=64, description="slots per foveal ring")
    periphery_rings: int = Field(4, ge=1, le=16, description="rings of feature slots in the periphery")
    periphery_per_ring: int = Field(8, ge=3, le=64, description="slots per peripheral ring")
    lk_window: int = Field(9, ge=5, le=41, description="Lucas-Kanade window side, px")
    lk_levels: int = Field(3, ge=0, le=6, description="pyramid levels above the image")
    hypotheses: int = Field(16, ge=1, le=1000, description="RANSAC hypotheses per frame")
    inlier_px: float = Field(1.0, gt=0, description="largest residual of an inlier, px")
    min_inliers: int = Field(6, ge=2, description="fewest inliers for a rotation")
    exclusion_px: float = Field(6.0, ge=0, description="margin around the target without features, px")
    max_dt: float = Field(0.25, gt=0, description="longest frame gap that still gives flow, s")
    min_dt: float = Field(1e-3, gt=0, description="shortest frame gap that gives flow, s (1 kHz frames)")
    seed: int = Field(0, ge=0, description="seed of the feature re-seeding and RANSAC")

    def params(self) -> dict[str, Scalar]:
        return dict(self.model_dump())

    def updated(self, changes: dict[str, Scalar]) -> VisionConfig:
        """A copy with ``changes`` applied and validated; ValueError names unknown keys."""
        return updated(self, changes, type(self).model_fields)  # (every one is settable)

    def lens(self, datasheet: LensModel | None = None) -> LensModel:
        """The datasheet lens (default: ESCHeR's) at this config's frame size."""
        if datasheet is None:
            return LensModel(width=self.width, height=self.height)
        if (datasheet.width, datasheet.height) == (self.width, self.height):
            return datasheet
        return LensModel.model_validate({**datasheet.model_dump(), "width": self.width, "height": self.height})


@dataclass
class _Previous:
    t: float
    image: np.ndarray
    blob: Blob | None


class VisionCore:
    """One eye's vision: call :meth:`process` with that eye's frames in order."""

    def __init__(self, eye: str, config: VisionConfig | None = None, lens: LensModel | None = None) -> None:
        if eye not in EYES:
            raise ValueError(f"eye must be one of {list(EYES)}, got {eye!r}")
        self.eye = eye
        self.config = config or VisionConfig()
        self.lens = lens or self.config.lens()
        if (self.lens.width, self.lens.height) != (self.config.width, self.config.height):
            raise ValueError(f"lens is {self.lens.width}x{self.lens.height}, config expects "
                             f"{self.config.width}x{self.config.height}")
        c = self.config
        self.tracker = FlowTracker(self.lens, rings=(c.fovea_rings, c.periphery_rings),
                                   per_ring=(c.fovea_per_ring, c.periphery_per_ring), window=c.lk_window,
                                   levels=c.lk_levels, hypotheses=c.hypotheses, inlier_px=c.inlier_px,
                                   min_inliers=c.min_inliers, seed=c.seed + EYES.index(eye))
        self.center = self.lens.center
        self.processed = 0
        self.rejected: Counter[str] = Counter()
        self._prev: _Previous | None = None

    def reset(self) -> None:
        """Forget the previous frame (the next frame gives no flow)."""
        self._prev = None
        self.tracker.reset()

    def process(self, frame: Frame) -> TargetObservation:
        """The observation answering ``frame`` (same ``t`` and ``frame`` index); raises BadFrame."""
        try:
            image = self._image(frame)
        except BadFrame as exc:
            self.rejected[exc.reason] += 1
            raise
        c = self.config
        blob = find_target(image, c.threshold, min_area=c.min_area, window=c.search_window, soft=c.soft)
        prev = self._prev
        dt = frame.t - prev.t if prev is not None else 0.0
        if prev is not None and not c.min_dt <= dt <= c.max_dt:
            self.tracker.reset()
            prev = None
        rotation, tracked = None, 0
        if prev is not None:
            margin = c.lk_window / 2.0 + c.exclusion_px
            exclude = [(b.x, b.y, b.radius + margin) for b in (blob, prev.blob) if b is not None]
            rotation, tracked = self.tracker.track(prev.image, image, exclude)
        ego, target_flow = (0.0, 0.0), (0.0, 0.0)
        prev_blob = prev.blob if prev is not None else None
        if rotation is not None:
            # Self-motion (px/s) at the image centre and at the target's previous position.
            at = [self.center] + ([(prev_blob.x, prev_blob.y)] if prev_blob is not None else [])
            shift = ego_displacement(self.tracker.optics, rotation.matrix, np.array(at)) / dt
            ego = _clip_flow(shift[0])
        if blob is not None and prev_blob is not None:
            flow = np.array([blob.x - prev_blob.x, blob.y - prev_blob.y]) / dt
            if rotation is not None:
                flow -= shift[1]
            target_flow = _clip_flow(flow)
        self._prev = _Previous(frame.t, image, blob)
        self.processed += 1
        return self._observation(frame, blob, target_flow, ego, tracked,
                                 rotation.inlier_ratio if rotation is not None else 0.0)

    def _observation(self, frame: Frame, blob: Blob | None, target_flow: tuple[float, float],
                     ego: tuple[float, float], tracked: int, inlier_ratio: float) -> TargetObservation:
        common: dict[str, Any] = {
            "t": frame.t, "frame": frame.frame, "eye": self.eye, "target_flow": target_flow,
            "ego_flow": ego, "features": tracked, "inlier_ratio": inlier_ratio}
        if blob is None:
            return TargetObservation(seen=False, **common)
        x, y, z = self.tracker.optics.unproject(blob.x, blob.y)
        h, v = math.atan2(x, z), math.atan2(y, math.hypot(x, z))  # as optics.lens.direction_angles
        return TargetObservation(
            seen=True, centroid=(blob.x, blob.y),
            error=(blob.x - self.center[0], blob.y - self.center[1]),
            error_deg=(math.degrees(h), math.degrees(v)), **common)

    def _image(self, frame: Frame) -> np.ndarray:
        """The frame's grey pixels (H × W uint8, C-contiguous), or BadFrame saying why not."""
        c = self.config
        if frame.eye != self.eye:
            raise BadFrame("eye", f"frame {frame.frame} is from the {frame.eye} eye; this core is the {self.eye}")
        if not frame.data:
            raise BadFrame("empty", f"frame {frame.frame} has no pixel data")
        if len(frame.data) != frame.height * frame.step:
            raise BadFrame("buffer", f"frame {frame.frame} has {len(frame.data)} bytes, header says "
                                     f"{frame.height} x {frame.step} = {frame.height * frame.step}")
        if (frame.width, frame.height) != (c.width, c.height):
            raise BadFrame("size", f"frame {frame.frame} is {frame.width}x{frame.height}, expected "
                                   f"{c.width}x{c.height} (the configured lens)")
        channels = frame.channels
        if frame.step < frame.width * channels:
            raise BadFrame("buffer", f"frame {frame.frame} step {frame.step} < width x channels")
        rows = np.frombuffer(frame.data, dtype=np.uint8).reshape(frame.height, frame.step)
        pixels = rows[:, : frame.width * channels]
        if channels == 1:
            return np.ascontiguousarray(pixels)
        code = cv2.COLOR_RGB2GRAY if frame.encoding == "rgb8" else cv2.COLOR_BGR2GRAY
        return cv2.cvtColor(np.ascontiguousarray(pixels).reshape(frame.height, frame.width, 3), code)


def _clip_flow(flow: np.ndarray) -> tuple[float, float]:
    x, y = np.clip(flow[:2], -MAX_FLOW, MAX_FLOW)
    return float(x), float(y)


@dataclass
class Reprocessed:
    """The result of running vision over recorded frames."""

    observations: list[TargetObservation]
    rejected: Counter[str]  # reason -> frames dropped


def reprocess(frames: Iterable[Frame], config: VisionConfig | None = None) -> Reprocessed:
    """Run fresh cores (one per eye) over ``frames`` in order, as the service would.

    For re-processing a recording with a changed algorithm or parameters: frames of
    both eyes may be interleaved; bad frames are skipped and counted, as live.
    """
    cfg = config or VisionConfig()
    lens = cfg.lens()
    cores = {eye: VisionCore(eye, cfg, lens) for eye in EYES}
    out: list[TargetObservation] = []
    rejected: Counter[str] = Counter()
    for frame in frames:
        try:
            out.append(cores[frame.eye].process(frame))
        except BadFrame as exc:
            rejected[exc.reason] += 1
    return Reprocessed(out, rejected)
