"""From a stream of frames to gestures, and from a gesture to a sensorimotor pattern (§4.2).

A gesture is found by the blank periods around it: it starts at the first frame on
which vision sees the target and ends at the last one before ``min_blank`` frames in a
row with nothing seen (shorter dropouts stay inside the gesture). Nobody tells the
memory where a gesture starts; the stimulus's label never reaches it. A stimulus that
never blanks (a target held in view for minutes) is cut into *episodes*, each handed out
like a gesture (``Gesture.cut``): the first after ``window`` frames (longer than any
gesture), the next every ``episode`` frames while the stretch goes on, so that what the
head does over a long stretch is remembered and recognised like any behaviour, and soon.

The pattern of a gesture: each joint's motor command, as a displacement from the
gesture's start (a position command minus the first one; a velocity command
integrated), and the target's optical flow in each eye (x and y), every ``stride``-th
frame. Each sequence is resampled to ``samples`` points (10, as in the paper) and
normalised, which removes the gesture's duration and amplitude; the sequences are
then butted together into one fixed-length vector.

Normalisation is per *group* by default (the four motor sequences share one scale,
the flow components another; each sequence loses its mean): the paper's "each
sequence is normalised" would, taken per sequence, blow a still joint's noise up to
the same size as the moving joint's motion and erase the very difference between a
horizontal and a vertical gesture. ``per="sequence"`` is available, with a noise
floor under each scale.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from escher.schemas.messages import JOINTS

FLOW_CHANNELS: tuple[str, ...] = ("left_x", "left_y", "right_x", "right_y")


@dataclass(frozen=True)
class FrameSample:
    """What one frame tells the memory: seen?, each joint's command, each eye's flow."""

    frame: int
    t: float
    seen: bool
    command: dict[str, float]  # joint -> commanded value (position rad, or rate rad/s)
    kind: dict[str, str]  # joint -> position | velocity | hold
    flow: tuple[float, ...]  # FLOW_CHANNELS, px/s (zeros where the eye sees nothing)
    playback: bool = False  # some controller was playing a memory prototype


@dataclass
class Gesture:
    """The frames of one gesture, from its first to its last seen frame."""

    samples: list[FrameSample]
    index: int = 0
    cut: bool = False  # ended by the episode length (no blank): the next one starts at the next frame
    after_cut: bool = False  # began where an episode was cut: the same stretch goes on

    @property
    def part(self) -> str:
        """What part of a stretch it is: a whole ``gesture`` (between blanks), the ``onset``
        episode of a stretch with no blank, an ``episode`` that goes on from one, or the
        ``end`` of such a stretch (after its last episode, ended by a blank)."""
        return {(False, False): "gesture", (True, False): "onset", (True, True): "episode",
                (False, True): "end"}[(self.cut, self.after_cut)]

    @property
    def start(self) -> int:
        return self.samples[0].frame

    @property
    def end(self) -> int:
        return self.samples[-1].frame

    @property
    def frames(self) -> int:
        return self.end - self.start + 1

    @property
    def contaminated(self) -> bool:
        """The memory's own output drove the head during it: not a pattern to learn from."""
        return any(s.playback for s in self.samples)


class Segmenter:
    """Cuts the frame stream into gestures at blank periods (no target seen)."""

    def __init__(self, min_blank: int = 4, min_frames: int = 10, window: int = 120, episode: int = 30) -> None:
        if min_blank < 1 or min_frames < 2 or not min_frames <= episode <= window:
            raise ValueError(f"min_blank must be ≥ 1, min_frames ≥ 2 and min_frames ≤ episode ≤ window, "
                             f"got {min_blank}, {min_frames}, {episode}, {window}")
        self.min_blank, self.min_frames, self.window, self.episode = min_blank, min_frames, window, episode
        self._open: list[FrameSample] = []
        self._blank = 0
        self._going_on = False  # the stretch goes on from an episode just cut
        self._open_after_cut = False  # the open part began that way
        self.count = 0  # gestures handed out
        self.discarded = 0  # too short to be a gesture

    def _length(self) -> int:
        return self.episode if self._going_on else self.window

    def closes_next(self) -> bool:
        """Whether the next frame may end a gesture: if nothing is seen on it (its blank
        period is then long enough), or if it is seen (an episode is then long enough)."""
        return (bool(self._open) and self._blank == self.min_blank - 1) or len(self._open) == self._length() - 1

    def add(self, sample: FrameSample) -> Gesture | None:
        """Feed one frame (in frame order); returns a gesture when its blank period is long
        enough, or an episode when a stretch without one is ``window`` frames long (or, if
        it goes on from one, ``episode`` frames)."""
        if sample.seen:
            if not self._open:
                self._open_after_cut = self._going_on
            self._open.append(sample)
            self._blank = 0
            if len(self._open) >= self._length():
                samples, self._open, self._going_on = self._open, [], True
                gesture = Gesture(samples, self.count, cut=True, after_cut=self._open_after_cut)
                self.count += 1
                return gesture
            return None
        self._blank += 1
        if self._blank >= self.min_blank:
            self._going_on = False  # a blank long enough: what comes next is a new stretch
        if not self._open:
            return None
        if self._blank < self.min_blank:
            self._open.append(sample)  # a dropout inside the gesture, for now
            return None
        while not self._open[-1].seen:
            self._open.pop()
        samples, self._open, self._blank = self._open, [], 0
        if samples[-1].frame - samples[0].frame + 1 < self.min_frames:
            self.discarded += 1
            return None
        gesture = Gesture(samples, self.count, after_cut=self._open_after_cut)
        self.count += 1
        return gesture


@dataclass(frozen=True)
class PatternSpec:
    """How a gesture becomes a pattern."""

    joints: tuple[str, ...] = JOINTS
    flow: bool = True
    samples: int = 10
    stride: int = 1
    per: Literal["group", "sequence"] = "group"
    motor_floor: float = 1e-3  # rad: a displacement below this is noise, not motion
    flow_floor: float = 10.0  # px/s: a still target's flow (vision's noise) peaks at 7.3 over an episode
    detail: int = 32  # samples kept of the motor trajectories, for the prototype

    @property
    def length(self) -> int:
        return self.samples * (len(self.joints) + (len(FLOW_CHANNELS) if self.flow else 0))


@dataclass
class Pattern:
    """A gesture's fixed-length vector and what is needed to turn it back into motion."""

    vector: np.ndarray  # (spec.length,)
    motor: np.ndarray  # (joints, detail): displacement from the start / motor_scale
    motor_scale: float  # rad
    frames: int  # the gesture's duration, frames
    start: int
    end: int
    extra: dict[str, float] = field(default_factory=dict)


def displacement(values: np.ndarray, kinds: list[str], dt: np.ndarray) -> np.ndarray:
    """A joint's command sequence as displacement from its first value (rad).

    Position commands are angles: the displacement is the angle minus the first one; a
    ``hold`` (the controller saw nothing) repeats the last angle. Velocity commands are
    rates: integrated over the frame intervals ``dt``; a hold is a rate of zero.
    """
    values = np.asarray(values, float)
    moving = [k for k in kinds if k != "hold"]
    if len(set(moving)) > 1:
        return _mixed_displacement(values, kinds, dt)
    if moving and moving[0] == "velocity":
        rates = np.where(np.array(kinds) == "hold", 0.0, values)
        out = np.concatenate([[0.0], np.cumsum(rates[:-1] * dt)])
        return out
    held = values.copy()
    last = next((v for v, k in zip(values, kinds, strict=False) if k != "hold"), 0.0)
    for i, k in enumerate(kinds):
        if k == "hold":
            held[i] = last
        else:
            last = held[i]
    moved: np.ndarray = held - held[0]
    return moved


def _mixed_displacement(values: np.ndarray, kinds: list[str], dt: np.ndarray) -> np.ndarray:
    """Position and velocity commands in one sequence (a joint that took up a memory
    prototype, or gave one up): angles where it sent angles, rates integrated between."""
    first = next(k for k in kinds if k != "hold")
    angle = next(v for v, k in zip(values, kinds, strict=True) if k != "hold") if first == "position" else 0.0
    out = np.empty(len(values))
    for i, (v, k) in enumerate(zip(values, kinds, strict=True)):
        if k == "position":
            angle = float(v)
        elif i > 0 and kinds[i - 1] == "velocity":
            angle += float(values[i - 1] * dt[i - 1])
        out[i] = angle
    out -= out[0]
    return out


def resample(sequence: np.ndarray, n: int) -> np.ndarray:
    """``n`` points evenly spaced over the sequence, linearly interpolated (rows resampled)."""
    seq = np.atleast_2d(np.asarray(sequence, float))
    m = seq.shape[1]
    if m == 1:
        return np.repeat(seq, n, axis=1)
    at = np.linspace(0.0, m - 1, n)
    return np.vstack([np.interp(at, np.arange(m), row) for row in seq])


def normalise(group: np.ndarray, per: str, floor: float) -> tuple[np.ndarray, float]:
    """Remove each row's mean and divide by the group's (or each row's) peak; returns the scale."""
    centred = group - group.mean(axis=1, keepdims=True)
    if per == "sequence":
        scales = np.maximum(np.abs(centred).max(axis=1, keepdims=True), floor)
        return centred / scales, float(scales.max())
    scale = max(float(np.abs(centred).max()), floor)
    return centred / scale, scale


def build_pattern(gesture: Gesture, spec: PatternSpec) -> Pattern:
    """The fixed-length sensorimotor pattern of ``gesture`` (§4.2)."""
    samples = gesture.samples[:: spec.stride]
    if samples[-1] is not gesture.samples[-1]:
        samples = samples + [gesture.samples[-1]]
    t = np.array([s.t for s in samples])
    dt = np.diff(t) if len(t) > 1 else np.zeros(0)
    motor = np.vstack([
        displacement(np.array([s.command.get(j, 0.0) for s in samples]),
                     [s.kind.get(j, "hold") for s in samples], dt)
        for j in spec.joints
    ])
    motor_n, motor_scale = normalise(resample(motor, spec.samples), spec.per, spec.motor_floor)
    parts = [motor_n]
    if spec.flow:
        flow = np.array([s.flow for s in samples], float).T
        flow_n, flow_scale = normalise(resample(flow, spec.samples), spec.per, spec.flow_floor)
        parts.append(flow_n)
    else:
        flow_scale = 0.0
    vector = np.concatenate([p.ravel() for p in parts])
    peak = max(float(np.abs(motor).max()), spec.motor_floor)
    detail = resample(motor, spec.detail) / peak
    return Pattern(vector=vector, motor=detail, motor_scale=peak, frames=gesture.frames,
                   start=gesture.start, end=gesture.end,
                   extra={"flow_scale": flow_scale, "motor_group_scale": motor_scale})
