"""Ground truth for scoring: where a target really is relative to each eye.

Angular offsets use the decomposition the head's joints undo (see
:func:`.lens.direction_angles`): ``horizontal_deg`` = atan2(x, z), positive towards
image right; ``vertical_deg`` = atan2(y, hypot(x, z)), positive towards image down;
``theta_deg`` is the incidence angle from the optical axis. Nothing learned may read
these values.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .kinematics import EYES
from .lens import LensModel, direction_angles


@dataclass(frozen=True)
class EyeTruth:
    """A target as one eye sees it; u, v are NaN when not visible."""

    theta_deg: float
    horizontal_deg: float
    vertical_deg: float
    u: float
    v: float
    visible: bool
    distance: float


def eye_truth(lens: LensModel, position: np.ndarray, rotation: np.ndarray, point: np.ndarray) -> EyeTruth:
    """Truth of world ``point`` for a camera at ``position`` with camera-to-world ``rotation``."""
    d = np.asarray(rotation, float).T @ (np.asarray(point, float) - np.asarray(position, float))
    u, v, visible = lens.project(d)
    h, vert = direction_angles(d)
    theta = math.atan2(math.hypot(d[0], d[1]), d[2])
    return EyeTruth(
        theta_deg=math.degrees(theta),
        horizontal_deg=math.degrees(float(h)),
        vertical_deg=math.degrees(float(vert)),
        u=float(u),
        v=float(v),
        visible=bool(visible),
        distance=float(np.linalg.norm(d)),
    )


def head_truth(lens: LensModel, head: object, point: np.ndarray) -> dict[str, EyeTruth]:
    """Truth of ``point`` for both eyes of a head exposing ``eye_pose(eye)``."""
    out = {}
    for eye in EYES:
        pose = head.eye_pose(eye)  # type: ignore[attr-defined]
        out[eye] = eye_truth(lens, pose.position, pose.rotation, point)
    return out
