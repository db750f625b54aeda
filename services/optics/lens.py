"""ESCHeR's foveated wide-angle lens: projection curve, exact inverse, resolution.

The curve (DESIGN.md, "The foveated lens"), with incidence angle θ from the optical
axis and image radius r in pixels::

    r(θ) = f0 tan θ                          0  ≤ θ ≤ θ0   perspective fovea
    r(θ) = f0 tan θ0 + k θ1 ln(θ / θ0)       θ0 ≤ θ ≤ θ1   log-of-spherical
    r(θ) = r(θ1) + k (θ − θ1)                θ1 ≤ θ        spherical periphery

with f0 = magnification · k and k solved from r(θ1) = ``r_theta1_px``. The log
segment's slope k θ1/θ equals k at θ1, so r is C¹ there; at θ0 it is continuous in
value only (slope f0/cos²θ0 ≈ 7.71 k against 8 k), as on the real lens.

Conventions
-----------
Camera frame: +z along the optical axis (out of the lens), +x towards image right,
+y towards image down (OpenCV's). Pixel coordinates (u, v): u along +x, v along +y,
integer values at pixel *centres* (OpenCV's, so ``cv2.remap`` and a plain intensity
centroid agree with them); the optical axis meets the image at
``((width − 1)/2, (height − 1)/2)`` = (239.5, 239.5) for a 480 × 480 frame.

Directions with θ > θmax are outside the 120° field: :meth:`LensModel.project`
reports them invisible (and returns NaN pixels), never a wrapped position. The
curve functions themselves extrapolate the periphery linearly beyond θmax, which is
what image formation wants for pixels just outside the image circle.
"""

from __future__ import annotations

import math

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, PrivateAttr, model_validator

ArrayLike = np.ndarray | float


class LensModel(BaseModel):
    """The lens constants, validated; derived k, f0 and segment radii on the side.

    Every method is vectorised over numpy arrays. Angles are radians unless a name
    says ``_deg``.
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    theta0_deg: float = Field(2.5, gt=0, description="edge of the perspective fovea")
    theta1_deg: float = Field(20.0, gt=0, description="start of the spherical periphery")
    theta_max_deg: float = Field(60.0, gt=0, lt=90, description="half field of view")
    magnification: float = Field(7.7, gt=1, description="f0 / k, fovea against periphery")
    r_theta1_px: float = Field(140.0, gt=0, description="image radius at theta1")
    width: int = Field(480, gt=0)
    height: int = Field(480, gt=0)

    _k: float = PrivateAttr()
    _f0: float = PrivateAttr()
    _r0: float = PrivateAttr()

    @model_validator(mode="after")
    def _ordered(self) -> "LensModel":
        if not self.theta0_deg < self.theta1_deg < self.theta_max_deg:
            raise ValueError(
                "lens angles must satisfy theta0 < theta1 < theta_max, got "
                f"{self.theta0_deg}, {self.theta1_deg}, {self.theta_max_deg}"
            )
        return self

    def model_post_init(self, __context: object) -> None:
        t0, t1 = self.theta0, self.theta1
        # r(θ1) = k (m tan θ0 + θ1 ln(θ1/θ0)) = r_theta1_px, linear in k.
        k = self.r_theta1_px / (self.magnification * math.tan(t0) + t1 * math.log(t1 / t0))
        self._k = k
        self._f0 = self.magnification * k
        self._r0 = self._f0 * math.tan(t0)

    # ---- constants -------------------------------------------------------------
    @property
    def theta0(self) -> float:
        return math.radians(self.theta0_deg)

    @property
    def theta1(self) -> float:
        return math.radians(self.theta1_deg)

    @property
    def theta_max(self) -> float:
        return math.radians(self.theta_max_deg)

    @property
    def k(self) -> float:
        """Periphery scale, px per rad (≈ 131.8 for the default lens)."""
        return self._k

    @property
    def f0(self) -> float:
        """Foveal focal length, px per rad at the axis (= magnification · k)."""
        return self._f0

    @property
    def r0(self) -> float:
        """Image radius at θ0, where the fovea ends."""
        return self._r0

    @property
    def r1(self) -> float:
        """Image radius at θ1 (= ``r_theta1_px``)."""
        return self.r_theta1_px

    @property
    def r_max(self) -> float:
        """Radius of the image circle (θ = θmax), ≈ 232 px by default."""
        return float(self.radius(self.theta_max))

    @property
    def center(self) -> tuple[float, float]:
        """Pixel position (u, v) of the optical axis."""
        return ((self.width - 1) / 2.0, (self.height - 1) / 2.0)

    # ---- the curve -------------------------------------------------------------
    def radius(self, theta: ArrayLike) -> np.ndarray:
        """Image radius in px of incidence angle ``theta`` (rad, ≥ 0)."""
        th = np.asarray(theta, dtype=np.float64)
        t0, t1, k = self.theta0, self.theta1, self._k
        fovea = self._f0 * np.tan(np.minimum(th, t0))
        log_part = self._r0 + k * t1 * np.log(np.clip(th, t0, t1) / t0)
        return np.where(th <= t0, fovea, np.where(th <= t1, log_part, self.r1 + k * (th - t1)))

    def angle(self, r: ArrayLike) -> np.ndarray:
        """Incidence angle (rad) imaged at radius ``r`` px: the exact inverse of :meth:`radius`."""
        rr = np.asarray(r, dtype=np.float64)
        t0, t1, k = self.theta0, self.theta1, self._k
        fovea = np.arctan(np.minimum(rr, self._r0) / self._f0)
        log_part = t0 * np.exp((np.clip(rr, self._r0, self.r1) - self._r0) / (k * t1))
        return np.where(rr <= self._r0, fovea, np.where(rr <= self.r1, log_part, t1 + (rr - self.r1) / k))

    def resolution(self, theta: ArrayLike) -> np.ndarray:
        """Radial resolution dr/dθ in px per rad at incidence ``theta`` (rad).

        At θ0 the one-sided slopes differ; the fovea's is returned there.
        """
        th = np.asarray(theta, dtype=np.float64)
        t0, t1, k = self.theta0, self.theta1, self._k
        fovea = self._f0 / np.cos(np.minimum(th, t0)) ** 2
        log_part = k * t1 / np.clip(th, t0, t1)
        return np.where(th <= t0, fovea, np.where(th <= t1, log_part, np.full_like(th, k)))

    def resolution_deg(self, theta_deg: ArrayLike) -> np.ndarray:
        """Radial resolution in px per degree at incidence ``theta_deg`` (degrees)."""
        return self.resolution(np.radians(theta_deg)) * (math.pi / 180.0)

    def tangential_resolution(self, theta: ArrayLike) -> np.ndarray:
        """Tangential scale r(θ)/sin θ in px per rad (how wide a small object looks across the radius)."""
        th = np.asarray(theta, dtype=np.float64)
        s = np.sin(th)
        safe = np.where(s > 1e-12, s, 1.0)
        return np.where(s > 1e-12, self.radius(th) / safe, self._f0)

    # ---- camera frame <-> pixels -------------------------------------------------
    def project(self, direction: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Pixel position of camera-frame direction(s) ``direction`` (..., 3), any length.

        Returns ``(u, v, visible)``; ``visible`` is False beyond θmax (including
        anything behind the lens) and for zero or non-finite vectors, and there u, v
        are NaN.
        """
        d = np.asarray(direction, dtype=np.float64)
        x, y, z = d[..., 0], d[..., 1], d[..., 2]
        rho = np.hypot(x, y)
        theta = np.arctan2(rho, z)
        phi = np.arctan2(y, x)
        norm = np.hypot(rho, z)
        visible = np.isfinite(norm) & (norm > 0) & (theta <= self.theta_max)
        r = self.radius(theta)
        cx, cy = self.center
        u = np.where(visible, cx + r * np.cos(phi), np.nan)
        v = np.where(visible, cy + r * np.sin(phi), np.nan)
        return u, v, visible

    def unproject(self, u: ArrayLike, v: ArrayLike) -> np.ndarray:
        """Unit camera-frame ray(s) (..., 3) imaged at pixel (u, v).

        Pixels outside the image circle get the linearly extrapolated periphery
        (θ > θmax); use :meth:`in_field` to tell them apart.
        """
        cx, cy = self.center
        du = np.asarray(u, dtype=np.float64) - cx
        dv = np.asarray(v, dtype=np.float64) - cy
        r = np.hypot(du, dv)
        theta = self.angle(r)
        safe_r = np.where(r > 0, r, 1.0)
        s = np.sin(theta) / safe_r
        return np.stack([du * s, dv * s, np.cos(theta)], axis=-1)

    def in_field(self, u: ArrayLike, v: ArrayLike) -> np.ndarray:
        """True where pixel (u, v) lies inside the image circle (θ ≤ θmax)."""
        cx, cy = self.center
        return np.hypot(np.asarray(u) - cx, np.asarray(v) - cy) <= self.r_max

    def pixel_rays(self) -> np.ndarray:
        """Unit camera-frame ray of every pixel centre, shape (height, width, 3)."""
        v, u = np.mgrid[0 : self.height, 0 : self.width].astype(np.float64)
        return self.unproject(u, v)

    def angles_from_pixel(self, u: ArrayLike, v: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """Horizontal and vertical angular offsets (rad) of pixel (u, v) from the axis.

        horizontal = atan2(x, z) (positive to image right), vertical =
        atan2(y, hypot(x, z)) (positive to image down), of the pixel's ray — the
        decomposition the head's joints undo (vergence, then tilt).
        """
        d = self.unproject(u, v)
        return direction_angles(d)


def direction_angles(d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Horizontal atan2(x, z) and vertical atan2(y, hypot(x, z)) of camera-frame ``d`` (rad)."""
    d = np.asarray(d, dtype=np.float64)
    x, y, z = d[..., 0], d[..., 1], d[..., 2]
    return np.arctan2(x, z), np.arctan2(y, np.hypot(x, z))
