"""Foveated image formation: background through the lens plus analytic targets.

A frame is the :class:`~.panorama.PanoramaBackground` seen by the eye's rotation,
with every visible target drawn on top at its exact lens projection from the eye's
true position (so parallax between the eyes is right for vergence):

- a target whose apparent radius is under ``point_radius_px`` is a point light: a
  saturating Gaussian spot (the lens's blur of a bright point) centred on the exact
  sub-pixel projection, so an intensity centroid recovers it to a small fraction of
  a pixel;
- a larger sphere is drawn through the lens exactly: each pixel's own ray is tested
  against the sphere's angular disc, with a one-pixel soft edge, so it shows the
  true apparent size and the lens's distortion of its shape.

Targets are alpha-blended (``out = bg + α (intensity − bg)``) in list order.
A target whose centre lies beyond θmax is not drawn (never wrapped).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from .kinematics import EYES
from .lens import LensModel
from .panorama import BackgroundConfig, PanoramaBackground


@dataclass(frozen=True)
class TargetSpec:
    """A stimulus object at one instant: world position (m), radius (m; 0 = point light),
    grey level 0–255, and a scorer-only label (e.g. the current gesture)."""

    position: tuple[float, float, float]
    radius: float = 0.0
    intensity: float = 255.0
    label: str | None = None


class RenderConfig(BaseModel):
    """Image formation parameters."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    background: BackgroundConfig = Field(default_factory=BackgroundConfig)
    psf_sigma_px: float = Field(1.0, gt=0, description="Gaussian blur of a point light")
    psf_gain: float = Field(4.0, ge=1, description="peak gain before saturation (a bright light blooms)")
    point_radius_px: float = Field(1.5, gt=0, description="apparent radius below which a target is a point")


class Renderer:
    """Forms both eyes' images; construct once (it builds the panorama and ray tables)."""

    def __init__(self, lens: LensModel | None = None, config: RenderConfig | None = None,
                 texture: np.ndarray | None = None):
        self.lens = lens or LensModel()
        self.config = config or RenderConfig()
        self.background = PanoramaBackground(self.lens, self.config.background, texture)
        self._rays = self.lens.pixel_rays()
        theta = np.arccos(np.clip(self._rays[..., 2], -1.0, 1.0))
        # Angle subtended by one pixel along the radius: the soft edge of a disc.
        self._pixel_angle = 1.0 / self.lens.resolution(theta)

    def render(self, position: np.ndarray, rotation: np.ndarray, targets: Sequence[TargetSpec] = ()) -> np.ndarray:
        """The uint8 image (height × width) of a camera at ``position`` with rotation ``rotation``."""
        img = self.background.render(rotation)
        for target in targets:
            self._draw(img, np.asarray(position, float), np.asarray(rotation, float), target)
        return img

    def render_eyes(self, head: object, targets: Sequence[TargetSpec] = ()) -> dict[str, np.ndarray]:
        """Both eyes' images for a head exposing ``eye_pose(eye)`` (e.g. :class:`~.head.Head`)."""
        out = {}
        for eye in EYES:
            pose = head.eye_pose(eye)  # type: ignore[attr-defined]
            out[eye] = self.render(pose.position, pose.rotation, targets)
        return out

    # ---- targets ---------------------------------------------------------------
    def _draw(self, img: np.ndarray, position: np.ndarray, rotation: np.ndarray, target: TargetSpec) -> None:
        d = rotation.T @ (np.asarray(target.position, float) - position)
        dist = float(np.linalg.norm(d))
        if not math.isfinite(dist) or dist <= target.radius or dist == 0.0:
            return
        pu, pv, visible = self.lens.project(d)
        if not bool(visible):
            return
        u, v = float(pu), float(pv)
        if target.radius > 0:
            theta = math.atan2(math.hypot(d[0], d[1]), d[2])
            rho = math.asin(target.radius / dist)
            a_rad = float(self.lens.resolution(theta)) * rho
            a_tan = float(self.lens.tangential_resolution(theta)) * rho
            extent = max(a_rad, a_tan)
        else:  # a point light has no extent (and the lens calls cost more than the spot)
            rho = extent = 0.0
        if extent < self.config.point_radius_px:
            sigma = math.hypot(self.config.psf_sigma_px, extent / 2.0)
            half = int(math.ceil(4.0 * sigma))
            box = self._box(u, v, half)
            if box is None:
                return
            y0, y1, x0, x1 = box
            yy, xx = np.mgrid[y0:y1, x0:x1]
            r2 = (xx - u) ** 2 + (yy - v) ** 2
            alpha = np.minimum(1.0, self.config.psf_gain * np.exp(-r2 / (2.0 * sigma * sigma)))
        else:
            box = self._box(u, v, int(math.ceil(extent + 3)))
            if box is None:
                return
            y0, y1, x0, x1 = box
            cosang = self._rays[y0:y1, x0:x1] @ (d / dist)
            ang = np.arccos(np.clip(cosang, -1.0, 1.0))
            alpha = np.clip((rho - ang) / self._pixel_angle[y0:y1, x0:x1] + 0.5, 0.0, 1.0)
        patch = img[y0:y1, x0:x1].astype(np.float64)
        patch += alpha * (float(target.intensity) - patch)
        inside = self.background._mask[y0:y1, x0:x1] > 0
        img[y0:y1, x0:x1] = np.where(inside, np.clip(np.rint(patch), 0, 255), 0).astype(np.uint8)

    def _box(self, u: float, v: float, half: int) -> tuple[int, int, int, int] | None:
        x0, x1 = max(0, int(math.floor(u)) - half), min(self.lens.width, int(math.floor(u)) + half + 2)
        y0, y1 = max(0, int(math.floor(v)) - half), min(self.lens.height, int(math.floor(v)) + half + 2)
        if x0 >= x1 or y0 >= y1:
            return None
        return y0, y1, x0, x1
