"""Synthetic messages for the view's tests: frames, observations, diagnostics."""

from __future__ import annotations

import numpy as np

from escher.schemas.messages import FelDiagnostics, Frame, TargetObservation

SIZE = 480
CENTRE = (SIZE - 1) / 2.0


def frame(eye: str = "left", k: int = 0, value: int = 60, size: int = SIZE) -> Frame:
    """A uniform grey mono8 frame ``k`` (``value`` tells frames apart in a panel)."""
    data = np.full((size, size), value, np.uint8).tobytes()
    return Frame(t=k / 30, frame=k, eye=eye, width=size, height=size, step=size, data=data)


def target(eye: str = "left", k: int = 0, centroid: tuple[float, float] | None = (300.0, 150.0),
           size: int = SIZE) -> TargetObservation:
    """Vision's answer for frame ``k``: seen at ``centroid``, or unseen if it is None."""
    if centroid is None:
        return TargetObservation(t=k / 30, frame=k, eye=eye, seen=False)
    c = (size - 1) / 2.0
    return TargetObservation(t=k / 30, frame=k, eye=eye, seen=True, centroid=centroid,
                             error=(centroid[0] - c, centroid[1] - c))


def diagnostics(joint: str = "pan", k: int = 0, dominance: float = 0.25) -> FelDiagnostics:
    return FelDiagnostics(t=k / 30, frame=k, joint=joint, mode="adaptive",
                          u_fb=1.0 - dominance, u_nn=dominance, dominance=dominance)
