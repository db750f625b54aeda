"""Eye images with ground truth from the plant's renderer, for vision's tests and benchmark.

Not part of the service. A :class:`Scene` poses the head with its exact kinematics
(:func:`escher.services.optics.kinematics.eye_pose`, no physics needed), forms each
eye's image with the plant's own :class:`~escher.services.optics.render.Renderer`
(textured panorama through the foveated lens, point lights and spheres drawn at their
exact projection) and records the truth of the first target with the plant's
:func:`~escher.services.optics.truth.eye_truth`. So vision is measured on the very
frames the plant publishes.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from escher.schemas.messages import JOINTS, EyeName, Frame
from escher.services.optics.kinematics import HeadConfig, eye_pose
from escher.services.optics.lens import LensModel
from escher.services.optics.render import RenderConfig, Renderer, TargetSpec
from escher.services.optics.truth import eye_truth


@dataclass(frozen=True)
class Truth:
    """The first target as one eye saw it, and how that eye was turned."""

    rotation: np.ndarray  # camera-to-world rotation of the eye
    position: np.ndarray  # camera centre, world, m
    pixel: tuple[float, float] | None  # projected target centre (u, v); None if not visible
    target: np.ndarray | None  # the target's world position


def rest_joints(**angles_deg: float) -> dict[str, float]:
    """Joint angles (rad) with the given ones in degrees, the rest 0."""
    unknown = set(angles_deg) - set(JOINTS)
    if unknown:
        raise ValueError(f"unknown joints {sorted(unknown)}; expected some of {list(JOINTS)}")
    return {j: math.radians(angles_deg.get(j, 0.0)) for j in JOINTS}


class Scene:
    """The plant's image formation for one head, posed by joint angles."""

    def __init__(self, lens: LensModel | None = None, render: RenderConfig | None = None,
                 head: HeadConfig | None = None) -> None:
        self.lens = lens or LensModel()
        self.head = head or HeadConfig()
        self.renderer = Renderer(self.lens, render or RenderConfig())

    def point_at(self, eye: str, q: dict[str, float], azimuth_deg: float, elevation_deg: float,
                 distance: float = 2.0) -> np.ndarray:
        """World position seen by ``eye`` at joints ``q`` at the given angles from its axis
        (azimuth towards image right, elevation towards image down), ``distance`` m away."""
        pos, rot = eye_pose(self.head, q, eye)
        az, el = math.radians(azimuth_deg), math.radians(elevation_deg)
        d_cam = np.array([math.sin(az) * math.cos(el), math.sin(el), math.cos(az) * math.cos(el)])
        return pos + distance * (rot @ d_cam)

    def image(self, eye: str, q: dict[str, float], targets: Sequence[TargetSpec] = ()) -> tuple[np.ndarray, Truth]:
        """The eye's grey image (uint8) and the truth about the first target in it."""
        pos, rot = eye_pose(self.head, q, eye)
        img = self.renderer.render(pos, rot, targets)
        if not targets:
            return img, Truth(rot, pos, None, None)
        point = np.asarray(targets[0].position, dtype=np.float64)
        et = eye_truth(self.lens, pos, rot, point)
        pixel = (et.u, et.v) if et.visible else None
        return img, Truth(rot, pos, pixel, point)

    def frame(self, eye: EyeName, q: dict[str, float], targets: Sequence[TargetSpec] = (), *,
              t: float, index: int) -> tuple[Frame, Truth]:
        """A :class:`Frame` message of the eye's image (joint angles attached) and its truth."""
        img, truth = self.image(eye, q, targets)
        h, w = img.shape
        msg = Frame(t=t, frame=index, eye=eye, width=w, height=h, step=w,
                    joints={j: float(q[j]) for j in JOINTS}, data=img.tobytes())
        return msg, truth


def light(position: np.ndarray, radius: float = 0.0, intensity: float = 255.0) -> TargetSpec:
    """A target spec at a world position (a point light unless ``radius`` > 0)."""
    p = np.asarray(position, dtype=np.float64)
    return TargetSpec((float(p[0]), float(p[1]), float(p[2])), radius=radius, intensity=intensity)


def own_image_velocity(lens: LensModel, prev: Truth, cur: Truth, dt: float) -> tuple[float, float] | None:
    """The target's own image velocity (px/s): where it is now minus where the world-fixed
    point that was under it at the previous frame is now (the self-motion-free flow)."""
    if prev.pixel is None or cur.pixel is None or prev.target is None or dt <= 0:
        return None
    u, v, visible = lens.project(cur.rotation.T @ (prev.target - cur.position))
    if not bool(visible):
        return None
    return ((cur.pixel[0] - float(u)) / dt, (cur.pixel[1] - float(v)) / dt)
