"""Synthetic gesture streams with known boundaries and labels, for the memory's tests."""

from __future__ import annotations

import math

import numpy as np

from escher.services.memory.pattern import FrameSample

KINDS = ("horizontal", "vertical", "circular", "depth")
#: two more kinds, for maps that must find up to six: a diagonal sweep, and the circle
#: turned the other way
MORE_KINDS = ("diagonal", "counter")


def motion(kind: str, amp: float, ph: float) -> tuple[float, float, float, float, float, float]:
    """(tilt, vergence_left, vergence_right, flow_x, flow_y, depth_flow) of one gesture phase."""
    s, c = math.sin(ph), math.cos(ph)
    return {
        "horizontal": (0.0, amp * s, amp * s, c, 0.0, 0.0),
        "vertical": (amp * s, 0.0, 0.0, 0.0, c, 0.0),
        "circular": (-amp * c, amp * s, amp * s, c, s, 0.0),
        "depth": (0.0, 0.3 * amp * s, -0.3 * amp * s, 0.0, 0.0, c),
        "diagonal": (amp * s, amp * s, amp * s, c, c, 0.0),
        "counter": (amp * c, amp * s, amp * s, c, -s, 0.0),
    }[kind]


def stream(n: int, seed: int = 0, kinds: tuple[str, ...] = KINDS, noise: float = 0.002,
           ) -> tuple[list[FrameSample], list[tuple[int, int, str]]]:
    """``n`` gestures of random kind, amplitude and duration between blanks.

    Returns the frames and the truth: (first frame, last frame, kind) of each gesture.
    Commands are position commands (pan held), flows in px/s.
    """
    rng = np.random.default_rng(seed)
    frames: list[FrameSample] = []
    truth = []
    k = 0

    def add(seen: bool, tilt: float, vl: float, vr: float, flow: tuple[float, float, float, float]) -> None:
        nonlocal k
        cmd = {"pan": 0.0, "tilt": tilt + noise * rng.normal(), "vergence_left": vl + noise * rng.normal(),
               "vergence_right": vr + noise * rng.normal()}
        kind = {"pan": "hold",
                **{j: "position" if seen else "hold" for j in ("tilt", "vergence_left", "vergence_right")}}
        frames.append(FrameSample(frame=k, t=k / 30, seen=seen, command=cmd, kind=kind, flow=flow))
        k += 1

    for _ in range(n):
        for _ in range(int(rng.integers(15, 30))):
            add(False, 0.0, 0.0, 0.0, (0.0, 0.0, 0.0, 0.0))
        kind = kinds[int(rng.integers(len(kinds)))]
        amp = float(rng.uniform(0.05, 0.2))
        length = int(rng.integers(45, 75))
        start = k
        for i in range(length):
            ph = 2 * math.pi * i / (length - 1)
            tilt, vl, vr, fx, fy, fd = motion(kind, amp, ph)
            gain = 600 * amp * 2 * math.pi / (length / 30)
            f = (gain * (fx + 0.2 * fd), gain * fy, gain * (fx - 0.2 * fd), gain * fy)
            f = tuple(v + 3.0 * rng.normal() for v in f)
            add(True, tilt, vl, vr, f)
        truth.append((start, k - 1, kind))
    for _ in range(10):
        add(False, 0.0, 0.0, 0.0, (0.0, 0.0, 0.0, 0.0))
    return frames, truth


def still(frames: int, start: int = 0, seed: int = 0, noise: float = 0.0002) -> list[FrameSample]:
    """A target held still in view for ``frames`` frames from frame ``start``: the joints hold
    (position commands within ``noise`` rad) and the flow is vision's centroid noise."""
    rng = np.random.default_rng(seed)
    out = []
    for k in range(start, start + frames):
        cmd = {"pan": 0.0, **{j: 0.05 + noise * rng.normal() for j in ("tilt", "vergence_left", "vergence_right")}}
        kind = {"pan": "hold", **{j: "position" for j in ("tilt", "vergence_left", "vergence_right")}}
        out.append(FrameSample(frame=k, t=k / 30, seen=True, command=cmd, kind=kind,
                               flow=tuple(float(v) for v in 3.0 * rng.normal(size=4))))
    return out


def sweep(kind: str, frames: int, start: int = 0, amp: float = 0.12, seed: int = 0) -> list[FrameSample]:
    """One cycle of a gesture of ``kind`` drawn out over ``frames`` frames from ``start``,
    with no blank around it (as ``stream`` draws its gestures, slower)."""
    rng = np.random.default_rng(seed)
    out = []
    for i in range(frames):
        tilt, vl, vr, fx, fy, fd = motion(kind, amp, 2 * math.pi * i / (frames - 1))
        gain = 600 * amp * 2 * math.pi / (frames / 30)
        flow = (gain * (fx + 0.2 * fd), gain * fy, gain * (fx - 0.2 * fd), gain * fy)
        cmd = {"pan": 0.0, "tilt": tilt, "vergence_left": vl, "vergence_right": vr}
        kinds = {"pan": "hold", **{j: "position" for j in ("tilt", "vergence_left", "vergence_right")}}
        out.append(FrameSample(frame=start + i, t=(start + i) / 30, seen=True, command=cmd, kind=kinds,
                               flow=tuple(float(v + 3.0 * rng.normal()) for v in flow)))
    return out
