"""The oracle gaze controller: exact lens and kinematics (the paper's "preprogrammed" approach).

For comparison only — nothing learned may call it. Given the observed pixel
position of the target in each eye and the joint angles at exposure, it
back-projects each pixel through the exact lens inverse and forward kinematics,
triangulates the target, and solves the head's inverse kinematics in closed form:

1. pan turns a fraction ``pan_share`` of the way towards the target's azimuth
   (0: the eyes do all horizontal work; 1: the head faces the target);
2. tilt puts the target in the plane of the two eyes (exact, with the eyes
   ``eye_height`` above the tilt axis);
3. each vergence turns its own eye to its own azimuth of the target in that plane.

With both eyes seeing the target this puts it on both optical axes (within joint
limits). With one eye only, the target is assumed at ``default_distance_m`` along
that eye's ray. With none, it returns ``None`` (hold).

Wrapping per joint: call :meth:`OracleGaze.solve` once per frame and give each
joint's controller its own entry (position commands, rad, already clipped to
limits) — e.g. the adapter's ``oracle`` mode for ``tilt`` sends ``solve(...)["tilt"]``.
"""

from __future__ import annotations

import math

import numpy as np

from escher.services.optics.kinematics import EYE_JOINT, EYES, JOINTS, HeadConfig, eye_pose, rot_z, tilt_frame
from escher.services.optics.lens import LensModel

Pixel = tuple[float, float]


class OracleGaze:
    """Model-based gaze: pixels + joint angles in, joint position targets out."""

    def __init__(
        self,
        lens: LensModel | None = None,
        config: HeadConfig | None = None,
        pan_share: float = 0.5,
        default_distance_m: float = 1.5,
        max_distance_m: float = 100.0,
    ) -> None:
        if not 0.0 <= pan_share <= 1.0:
            raise ValueError(f"pan_share must be in [0, 1], got {pan_share}")
        self.lens = lens or LensModel()
        self.config = config or HeadConfig()
        self.pan_share = pan_share
        self.default_distance_m = default_distance_m
        self.max_distance_m = max_distance_m

    def target_point(self, pixels: dict[str, Pixel | None], q: dict[str, float]) -> np.ndarray | None:
        """World position of the target seen at ``pixels`` (per eye, None if unseen) with joints ``q``."""
        rays = {}
        for eye in EYES:
            px = pixels.get(eye)
            if px is None:
                continue
            pos, rot = eye_pose(self.config, q, eye)
            rays[eye] = (pos, rot @ self.lens.unproject(px[0], px[1]))
        if not rays:
            return None
        if len(rays) == 1:
            pos, d = next(iter(rays.values()))
            return pos + self.default_distance_m * d
        (p1, d1), (p2, d2) = rays["left"], rays["right"]
        # Closest points of the two rays p1 + s d1 and p2 + t d2.
        w = p1 - p2
        b, d, e = d1 @ d2, d1 @ w, d2 @ w
        denom = 1.0 - b * b
        if denom < 1e-12:
            s = t = self.max_distance_m
        else:
            s, t = (b * e - d) / denom, (e - b * d) / denom
        if not (0.0 < s < self.max_distance_m and 0.0 < t < self.max_distance_m):
            # Parallel or diverging rays: the target is (as good as) at infinity.
            s = t = self.max_distance_m
        return 0.5 * ((p1 + s * d1) + (p2 + t * d2))

    def solve_point(self, point: np.ndarray, q: dict[str, float]) -> dict[str, float]:
        """Joint targets (rad, clipped) that put world ``point`` on both optical axes."""
        cfg = self.config
        p = np.asarray(point, float)
        pan_goal = math.atan2(p[1], p[0])
        pan = q["pan"] + self.pan_share * _wrap(pan_goal - q["pan"])
        pan = self._clip("pan", pan)
        # Tilt: in the pan frame, relative to the tilt axis, z_t(τ) = z cos τ − x sin τ = eye_height.
        rel = rot_z(pan).T @ p - np.array([0.0, 0.0, cfg.tilt_height])
        x, z = rel[0], rel[2]
        rr = math.hypot(x, z)
        phi = math.atan2(x, z)
        tilt = math.acos(max(-1.0, min(1.0, cfg.eye_height / rr))) - phi if rr > 0 else q["tilt"]
        tilt = self._clip("tilt", tilt)
        out = {"pan": pan, "tilt": tilt}
        p_t, r_t = tilt_frame(cfg, {"pan": pan, "tilt": tilt})
        local = r_t.T @ (p - p_t)
        for eye in EYES:
            rel_e = local - cfg.eye_offset(eye)
            out[EYE_JOINT[eye]] = self._clip(EYE_JOINT[eye], math.atan2(rel_e[1], rel_e[0]))
        return {j: out[j] for j in JOINTS}

    def solve(self, pixels: dict[str, Pixel | None], q: dict[str, float]) -> dict[str, float] | None:
        """Joint position targets from observed ``pixels`` at joint angles ``q``; None if unseen."""
        point = self.target_point(pixels, q)
        return None if point is None else self.solve_point(point, q)

    def _clip(self, joint: str, value: float) -> float:
        lim = self.config.limits[joint]
        return float(min(max(value, lim.lower), lim.upper))


def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


__all__ = ["OracleGaze"]
