"""Self-motion from the static background: sparse Lucas–Kanade flow and a rotation fit.

Features. A fixed layout of *slots*: one at the image centre, rings spread over the
perspective fovea (θ < 2.5°) and rings over the spherical periphery (θ > 20°); none in
the log-of-spherical zone between. There the radial resolution goes as 1/θ, so an eye
rotation stretches the image across one LK window and translational LK is biased:
measured on the plant's frames during a 60 °/s pan, median LK error 0.5 px there
against 0.07–0.1 px in the fovea and periphery, and fits with those features were
worse. Fovea and periphery are also the informative ends: the fovea sees 7.7× more
pixels per degree, the periphery gives the rotation a wide baseline.

Each slot holds a feature; one that tracked well (LK status, an inlier of the fit,
still inside its slot's cell) is tracked again from where it went, one that failed is
re-seeded at a random point of its cell (seeded generator). No corner detection ever
runs (``goodFeaturesToTrack`` alone costs 3.5 ms on this machine): slots settle on
textured spots by themselves, because features on flat patches fail and move on. LK
starts each feature where the previous frame pair's rotation would carry it
(``OPTFLOW_USE_INITIAL_FLOW``), which keeps sustained fast motion within its reach.

Model. The background is at infinity (a panorama), so between two frames of one eye
every background ray turns by the same rotation R of the eye. The lens curve is the
optics' datasheet here: tracked features are unprojected to rays through it, and R is
fitted so that the lens projection of R·ray lands on the tracked position. RANSAC on
2-point hypotheses (each an exact Kabsch rotation, scored by pixel residual) rejects
the target, mistracks and anything else that moves; a few Gauss–Newton steps on the
inliers' pixel residuals refine it (pixel residuals, not angles, because LK's error is
in pixels and the lens's scale differs 7.7× between fovea and periphery and up to
2.4× between radial and tangential directions). The ego-motion of any image point p
is then ``project(R · unproject(p)) − p``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import ArrayLike

from escher.services.optics.lens import LensModel


class Optics:
    """The lens curve as fast lookup tables: projection and unprojection of small point sets.

    ``LensModel``'s methods are exact but spend their time in Python attribute access
    on arrays of a few dozen points; here r(θ) is tabulated once (8192 samples, linear
    interpolation error below 1e-4 px) and both directions are one ``np.interp`` each.
    """

    def __init__(self, lens: LensModel, samples: int = 8192) -> None:
        self.theta_max = float(lens.theta_max)
        self._theta = np.linspace(0.0, self.theta_max + 0.25, samples)
        self._radius = np.asarray(lens.radius(self._theta), dtype=np.float64)
        self.cx, self.cy = lens.center
        self.r_max = float(lens.r_max)

    def project(self, d: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Pixels (u, v) of camera-frame directions ``d`` (..., 3) and whether each is in the field."""
        x, y, z = d[..., 0], d[..., 1], d[..., 2]
        rho = np.hypot(x, y)
        theta = np.arctan2(rho, z)
        scale = np.interp(theta, self._theta, self._radius) / np.maximum(rho, 1e-300)
        return self.cx + x * scale, self.cy + y * scale, theta <= self.theta_max

    def unproject(self, u: ArrayLike, v: ArrayLike) -> np.ndarray:
        """Unit rays (..., 3) of pixels (u, v)."""
        du, dv = np.asarray(u, dtype=np.float64) - self.cx, np.asarray(v, dtype=np.float64) - self.cy
        r = np.hypot(du, dv)
        theta = np.interp(r, self._radius, self._theta)
        s = np.sin(theta) / np.maximum(r, 1e-300)
        return np.stack([du * s, dv * s, np.cos(theta)], axis=-1)

    def in_field(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        return np.hypot(u - self.cx, v - self.cy) <= self.r_max


@dataclass(frozen=True)
class Rotation:
    """A fitted eye rotation between two frames (maps previous rays to current rays)."""

    matrix: np.ndarray  # 3 × 3
    tracked: int  # features LK tracked
    inliers: int  # of those, consistent with the rotation

    @property
    def inlier_ratio(self) -> float:
        return self.inliers / self.tracked if self.tracked else 0.0


def slot_layout(lens: LensModel, rings: tuple[int, int], per_ring: tuple[int, int],
                margin: float) -> tuple[np.ndarray, np.ndarray]:
    """Slot anchors (N, 2) px and each slot's cell radius (N,) px.

    One slot at the centre, ``rings[0]`` rings of ``per_ring[0]`` slots spread over the
    perspective fovea (r < r0) and ``rings[1]`` rings of ``per_ring[1]`` from the start
    of the spherical periphery (r1) to ``margin`` inside the image circle. Alternate
    rings are staggered by half a slot.
    """
    cx, cy = lens.center
    nf, npf = rings
    fovea = lens.r0 * (np.arange(1, nf + 1) - 0.25) / nf
    outer = lens.r_max - margin
    periphery = np.linspace(lens.r1, outer, npf) if npf > 1 else np.array([0.5 * (lens.r1 + outer)])
    radii = np.concatenate([fovea, periphery])
    counts = [per_ring[0]] * nf + [per_ring[1]] * npf
    first = radii[0] if len(radii) else lens.r0
    anchors, cells = [(cx, cy)], [0.5 * first]
    for j, (r, n) in enumerate(zip(radii, counts, strict=False)):
        gaps = [g for g in (r - (radii[j - 1] if j else 0.0), (radii[j + 1] - r) if j + 1 < len(radii) else None)
                if g is not None]
        cell = 0.5 * min(*gaps, 2.0 * math.pi * r / n)
        offset = 0.5 * (j % 2)
        for i in range(n):
            a = 2.0 * math.pi * (i + offset) / n
            anchors.append((cx + r * math.cos(a), cy + r * math.sin(a)))
            cells.append(cell)
    return np.array(anchors, dtype=np.float64), np.array(cells, dtype=np.float64)


def _rodrigues(w: np.ndarray) -> np.ndarray:
    """Rotation matrix of one rotation vector (3,)."""
    rot, _ = cv2.Rodrigues(np.asarray(w, dtype=np.float64).reshape(3, 1))
    return rot


def kabsch(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Rotations R minimising Σ |R p − q|² for ray sets p, q (..., N, 3) -> (..., 3, 3)."""
    h = np.swapaxes(p, -1, -2) @ q  # Σ p qᵀ
    u, _, vt = np.linalg.svd(h)
    v, ut = np.swapaxes(vt, -1, -2), np.swapaxes(u, -1, -2)
    fix = np.ones(u.shape[:-1])
    fix[..., -1] = np.sign(np.linalg.det(v @ ut))  # a rotation, never a reflection
    rotations: np.ndarray = v @ (fix[..., None] * ut)
    return rotations


_EPS = 1e-6
_PROBES = np.stack([np.eye(3)] + [_rodrigues(_EPS * e) for e in np.eye(3)])  # R ← exp([δ]×) R


class RotationFitter:
    """Robust fit of the eye rotation from tracked rays (RANSAC, then Gauss–Newton)."""

    def __init__(self, optics: Optics, *, hypotheses: int, inlier_px: float, min_inliers: int,
                 rng: np.random.Generator) -> None:
        self.optics = optics
        self.hypotheses, self.inlier_px, self.min_inliers = hypotheses, inlier_px, min_inliers
        self.rng = rng

    def _residuals(self, rot: np.ndarray, rays: np.ndarray, seen: np.ndarray) -> np.ndarray:
        """Pixel distance between projected R·rays and the tracked positions; rot (..., 3, 3)."""
        u, v, ok = self.optics.project(rays @ np.swapaxes(rot, -1, -2))
        return np.where(ok, np.hypot(u - seen[:, 0], v - seen[:, 1]), np.inf)

    def fit(self, rays: np.ndarray, seen: np.ndarray, tracked: int) -> tuple[Rotation | None, np.ndarray]:
        """Rotation mapping ``rays`` (N, 3, previous frame) onto pixels ``seen`` (N, 2), and
        the inlier mask; None if fewer than ``min_inliers`` agree."""
        n = len(rays)
        if n < max(2, self.min_inliers):
            return None, np.zeros(n, dtype=bool)
        targets = self.optics.unproject(seen[:, 0], seen[:, 1])
        pairs = self.rng.integers(0, n, size=(self.hypotheses, 2))
        pairs[:, 1] = (pairs[:, 0] + 1 + pairs[:, 1] % (n - 1)) % n  # two distinct features
        hyp = kabsch(rays[pairs], targets[pairs])
        res = self._residuals(hyp, rays, seen)
        good = res < self.inlier_px
        # Most inliers wins; among equals, the smaller summed inlier residual.
        score = good.sum(axis=1) - np.where(good, res, 0.0).sum(axis=1) / (self.inlier_px * n + 1.0)
        inliers = good[int(np.argmax(score))]
        if inliers.sum() < self.min_inliers:
            return None, inliers
        best = kabsch(rays[inliers], targets[inliers])
        for _ in range(2):  # refine on pixels, re-select inliers, refine again if they changed
            best = self._gauss_newton(best, rays[inliers], seen[inliers])
            again = self._residuals(best, rays, seen) < self.inlier_px
            if again.sum() < self.min_inliers:
                return None, again
            changed = bool((again != inliers).any())
            inliers = again
            if not changed:
                break
        return Rotation(best, tracked, int(inliers.sum())), inliers

    def _gauss_newton(self, rot: np.ndarray, rays: np.ndarray, seen: np.ndarray) -> np.ndarray:
        """One Gauss–Newton step on the pixel residuals, R ← exp([δ]×) R, numeric Jacobian."""
        u, v, ok = self.optics.project(rays @ np.swapaxes(_PROBES @ rot, -1, -2))  # (4, N)
        if not ok.all():
            return rot
        r0 = np.concatenate([u[0] - seen[:, 0], v[0] - seen[:, 1]])
        jac = np.concatenate([u[1:] - u[0], v[1:] - v[0]], axis=1).T / _EPS  # (2N, 3)
        try:
            delta = np.linalg.solve(jac.T @ jac, -(jac.T @ r0))
        except np.linalg.LinAlgError:  # degenerate geometry (all features on one ray)
            return rot
        refined: np.ndarray = _rodrigues(delta) @ rot
        return refined


class FlowTracker:
    """Per-eye sparse LK tracking on the slot layout and the rotation fit between frames."""

    def __init__(self, lens: LensModel, *, rings: tuple[int, int], per_ring: tuple[int, int], window: int, levels: int,
                 hypotheses: int, inlier_px: float, min_inliers: int, seed: int) -> None:
        self.optics = Optics(lens)
        self.window, self.levels = window, levels
        self.rng = np.random.default_rng(seed)
        margin = window / 2 + 3  # an LK window must not reach the black beyond the image circle
        self.anchors, self.cells = slot_layout(lens, rings, per_ring, margin=margin)
        self.r_limit = self.optics.r_max - margin
        self.points = self.anchors.copy()
        self.last: np.ndarray | None = None  # the previous frame pair's rotation, LK's prior
        self.fitter = RotationFitter(self.optics, hypotheses=hypotheses, inlier_px=inlier_px,
                                     min_inliers=min_inliers, rng=self.rng)
        self._criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 20, 0.01)

    @property
    def slots(self) -> int:
        return len(self.anchors)

    def reset(self) -> None:
        self.points = self.anchors.copy()
        self.last = None

    def track(self, prev: np.ndarray, cur: np.ndarray,
              exclude: list[tuple[float, float, float]]) -> tuple[Rotation | None, int]:
        """Fit the rotation from ``prev`` to ``cur`` (grey images of one eye); also return
        how many features LK tracked (the rotation is None if too few agree on one).

        ``exclude`` lists discs (x, y, radius) px where the target is (in either frame):
        features there are neither tracked nor used.
        """
        pts = self.points
        active = np.ones(len(pts), dtype=bool)
        for x, y, radius in exclude:
            active &= np.hypot(pts[:, 0] - x, pts[:, 1] - y) > radius
        idx = np.flatnonzero(active)
        if len(idx) == 0:
            return None, 0
        p0 = pts[idx].astype(np.float32).reshape(-1, 1, 2)
        flags, guess = 0, None
        if self.last is not None:  # start LK where the last frame's rotation would put them
            guess = (pts[idx] + ego_displacement(self.optics, self.last, pts[idx])).astype(np.float32).reshape(-1, 1, 2)
            flags = cv2.OPTFLOW_USE_INITIAL_FLOW
        p1, status, _ = cv2.calcOpticalFlowPyrLK(
            prev, cur, p0, guess, winSize=(self.window, self.window), maxLevel=self.levels,
            criteria=self._criteria, flags=flags)
        p1 = p1.reshape(-1, 2).astype(np.float64)
        ok = (status.ravel() == 1) & np.isfinite(p1).all(axis=1) & self.optics.in_field(p1[:, 0], p1[:, 1])
        sel = idx[ok]
        rays = self.optics.unproject(pts[sel, 0], pts[sel, 1])
        rotation, inl = self.fitter.fit(rays, p1[ok], tracked=len(sel))
        self.last = rotation.matrix if rotation is not None else None
        self._update_slots(sel, p1[ok], inl if rotation is not None else np.zeros(len(sel), bool), idx[~ok])
        return rotation, len(sel)

    def _update_slots(self, sel: np.ndarray, new: np.ndarray, inliers: np.ndarray, failed: np.ndarray) -> None:
        keep = sel[inliers]
        moved = new[inliers]
        stay = np.hypot(*(moved - self.anchors[keep]).T) <= self.cells[keep]
        self.points[keep[stay]] = moved[stay]
        lost = np.concatenate([keep[~stay], sel[~inliers], failed]).astype(int)
        if len(lost):
            a = self.rng.uniform(0.0, 2.0 * math.pi, len(lost))
            r = self.cells[lost] * np.sqrt(self.rng.uniform(0.0, 1.0, len(lost)))
            self.points[lost] = self.anchors[lost] + np.stack([r * np.cos(a), r * np.sin(a)], axis=1)
        # Keep every feature inside the usable disc (outer cells straddle its edge).
        c = np.array([self.optics.cx, self.optics.cy])
        off = self.points - c
        dist = np.hypot(off[:, 0], off[:, 1])
        far = dist > self.r_limit
        self.points[far] = c + off[far] * (self.r_limit / dist[far])[:, None]


def ego_displacement(optics: Optics, rotation: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Image displacement (N, 2) px that the eye rotation gives world-fixed points seen at
    ``points`` (N, 2); zero where the moved point leaves the field."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    u, v, ok = optics.project(optics.unproject(pts[:, 0], pts[:, 1]) @ rotation.T)
    out = np.stack([u - pts[:, 0], v - pts[:, 1]], axis=1)
    return np.where(ok[:, None], out, 0.0)
