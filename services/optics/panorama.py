"""The static background: a seeded textured panorama at infinity, seen through the lens.

The background is an equirectangular panorama of world directions (longitude about
world +z, colatitude from +z), so it depends only on the eye's rotation, never on its
position. Per frame the per-pixel camera rays (precomputed once from the lens
inverse) are rotated into the world and turned into panorama coordinates for
``cv2.remap``.

Cost. Doing that per pixel in numpy costs ~2.7 ms per eye (NOTES.md); here the
rays are rotated and converted (``cv2.transform``, ``cv2.cartToPolar``,
``cv2.phase``, float32) on a grid ``map_step`` times coarser and the map is
upsampled with ``cv2.resize``. The map is smooth in pixel space (the lens curve is
C¹ except for a 4 % slope step at θ0), so bilinear upsampling by 4 is accurate to
~0.1 px. Longitude is measured relative to the eye's own azimuth, so its 2π seam
lies behind the eye; only when the seam is in view (the gaze more than ~30° from
horizontal) does the coarse grid straddle it, and that frame falls back to the exact
per-pixel map.

Anti-aliasing. The lens's resolution falls from 17.7 px/deg at the axis to
2.3 px/deg in the periphery, so one panorama would either alias in the periphery or
blur the fovea. The panorama is a mip pyramid (``cv2.pyrDown``) packed into one
atlas, and each pixel reads the level that matches its radial footprint (a static
per-pixel choice, so a frame is still one ``cv2.remap``). The price of that single
remap is the nearest-level choice: the background's sharpness steps by 2 on two
fixed rings of the image.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from .lens import LensModel

TWO_PI = 2.0 * math.pi


class BackgroundConfig(BaseModel):
    """Texture and sampling parameters of the background."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    seed: int = 0
    width: int = Field(3600, ge=64, description="finest panorama width (px per 360 deg); height is half")
    mip_levels: int = Field(3, ge=1, le=5, description="pyramid levels; 1 samples the finest level only")
    map_step: int = Field(4, ge=1, le=16, description="coarse ray grid step (px); 1 = exact per-pixel map")
    low: int = Field(30, ge=0, le=255, description="darkest background grey")
    high: int = Field(170, ge=0, le=255, description="brightest background grey (targets are brighter)")
    rectangles: int = Field(1500, ge=0, description="random flat rectangles, for corners")


def make_texture(config: BackgroundConfig) -> np.ndarray:
    """A seeded, horizontally periodic equirectangular texture (uint8, height × width).

    Multi-octave value noise (cells 8–256 px) plus random flat grey rectangles of
    4–80 px, which give Lucas–Kanade and corner detectors plenty of structure at
    every scale the lens shows.
    """
    rng = np.random.default_rng(config.seed)
    w = config.width - config.width % 2
    h = w // 2
    acc = np.zeros((h, w), np.float32)
    for cell in (8, 16, 32, 64, 128, 256):
        gw, gh = max(w // cell, 1), max(h // cell, 1)
        grid = rng.standard_normal((gh + 2, gw)).astype(np.float32)
        pad = 3
        grid = np.concatenate([grid[:, -pad:], grid, grid[:, :pad]], axis=1)  # periodic in longitude
        cw, ch = w / gw, h / gh
        big = cv2.resize(grid, (int(round((gw + 2 * pad) * cw)), int(round((gh + 2) * ch))),
                         interpolation=cv2.INTER_CUBIC)
        x0, y0 = int(round(pad * cw)), int(round(ch))
        acc += math.sqrt(cell) * big[y0 : y0 + h, x0 : x0 + w]
    acc = (acc - acc.mean()) / (acc.std() + 1e-9)
    tex = np.clip(0.5 + 0.18 * acc, 0.0, 1.0)
    for _ in range(config.rectangles):
        cx, cy = rng.uniform(0, w), rng.uniform(0, h)
        sx, sy = rng.uniform(4, 80, size=2)
        grey = float(rng.uniform(0.0, 1.0))
        for shift in (-w, 0, w):  # draw across the seam too
            p0 = (int(cx - sx / 2 + shift), int(cy - sy / 2))
            p1 = (int(cx + sx / 2 + shift), int(cy + sy / 2))
            cv2.rectangle(tex, p0, p1, grey, thickness=-1)
    out = config.low + (config.high - config.low) * tex
    return np.clip(np.rint(out), 0, 255).astype(np.uint8)


class PanoramaBackground:
    """Renders the background seen by a camera of a given world rotation."""

    def __init__(self, lens: LensModel, config: BackgroundConfig | None = None, texture: np.ndarray | None = None):
        self.lens = lens
        self.config = config or BackgroundConfig()
        tex = make_texture(self.config) if texture is None else texture
        self._w0, self._h0 = tex.shape[1], tex.shape[0]
        levels = self.config.mip_levels
        if self._w0 % 2**levels or self._h0 % 2 ** (levels - 1):
            raise ValueError(f"texture {self._w0}x{self._h0} must halve evenly {levels - 1} times")
        self._atlas, rows = self._make_atlas(tex, levels)
        step = self.config.map_step
        hgt, wid = lens.height, lens.width
        rays = lens.pixel_rays()
        self._rays_full = rays.astype(np.float32)
        # Coarse grid at the pixel positions cv2.resize samples: dst x ↔ src (x + 0.5)/s − 0.5.
        cw, ch = math.ceil(wid / step), math.ceil(hgt / step)
        uu, vv = np.meshgrid((np.arange(cw) + 0.5) * (wid / cw) - 0.5, (np.arange(ch) + 0.5) * (hgt / ch) - 0.5)
        self._rays_coarse = lens.unproject(uu, vv).astype(np.float32)
        inside = lens.in_field(*np.meshgrid(np.arange(wid), np.arange(hgt)))
        self._mask = np.where(inside, 255, 0).astype(np.uint8)
        self._scale, self._offset = self._level_maps(rays, rows)
        self._split_levels()

    @staticmethod
    def _make_atlas(tex: np.ndarray, levels: int) -> tuple[np.ndarray, list[int]]:
        """Mip levels stacked into one image; returns it and each level's first row.

        Each level is tiled to 2·width + 1 columns, shifted by half a turn (see
        ``_map``), and padded with one replicated row above and below so bilinear
        reads at the poles never reach the neighbouring level.
        """
        blocks, rows, img, y = [], [], tex, 0
        width = 2 * tex.shape[1] + 1
        for lvl in range(levels):
            if lvl:
                img = cv2.pyrDown(img)
            half = img.shape[1] // 2
            tiled = np.concatenate([img[:, half:], img, img[:, : half + 1]], axis=1)
            tiled = np.concatenate([tiled[:1], tiled, tiled[-1:]], axis=0)
            block = np.zeros((tiled.shape[0], width), np.uint8)
            block[:, : tiled.shape[1]] = tiled
            blocks.append(block)
            rows.append(y + 1)
            y += tiled.shape[0]
        return np.ascontiguousarray(np.concatenate(blocks, axis=0)), rows

    def _split_levels(self) -> None:
        """The coarsest level's scale and offset, and the box of pixels that read finer levels."""
        s = self._scale[..., 0]
        base = float(s.min())  # the coarsest level: the most pixels
        self._base_scale = (base, base, 0.0, 0.0)
        self._base_offset = (0.0, float(self._offset[..., 1][s == base][0]), 0.0, 0.0)
        finer = np.argwhere(s != base)
        if not len(finer):
            self._box = None
            return
        (y0, x0), (y1, x1) = finer.min(axis=0), finer.max(axis=0) + 1
        self._box = (int(y0), int(y1), int(x0), int(x1))
        # Scales are powers of two, so the ratio to the base scale is exact.
        self._box_ratio = np.ascontiguousarray(self._scale[y0:y1, x0:x1] / np.float32(base))
        self._box_offset = np.ascontiguousarray(self._offset[y0:y1, x0:x1])

    def _level_maps(self, rays: np.ndarray, rows: list[int]) -> tuple[np.ndarray, np.ndarray]:
        """Per-pixel scale and offset from finest-level texels to the chosen level's atlas texels."""
        theta = np.arccos(np.clip(rays[..., 2], -1.0, 1.0))
        # Level of detail: log2 of a pixel's radial footprint in finest-level texels.
        lod = np.log2((self._w0 / TWO_PI) / self.lens.resolution(theta))
        level = np.clip(np.floor(lod + 0.5), 0, len(rows) - 1).astype(int)
        # pyrDown keeps every other texel, so level l's texel i sits on level 0's 2^l·i.
        s = (2.0**-level).astype(np.float32)
        scale = np.stack([s, s], axis=-1)
        offset = np.stack([np.zeros_like(s), np.asarray(rows, np.float32)[level]], axis=-1)
        return np.ascontiguousarray(scale), np.ascontiguousarray(offset)

    def _frame(self, rotation: np.ndarray) -> tuple[np.ndarray, float]:
        """The ray rotation into the azimuth-turned frame, and the column offset (see ``_map``)."""
        r = np.asarray(rotation, dtype=np.float64)
        azimuth = math.atan2(r[1, 2], r[0, 2])
        c, s = math.cos(azimuth), math.sin(azimuth)
        # Rotate into a frame turned by the eye's azimuth and negate x, y: phase() of
        # (−x', −y') is then lon − azimuth + π in [0, 2π), seam directly behind the eye.
        m = (np.array([[-c, -s, 0.0], [s, -c, 0.0], [0.0, 0.0, 1.0]]) @ r).astype(np.float32)
        # Column in the half-turn-shifted tiling: (lon + π)·sx − 0.5 − w0/2, plus w0 to stay ≥ 0.
        x_off = azimuth * (self._w0 / TWO_PI) - 0.5 + self._w0 / 2.0
        return m, x_off

    def _coarse(self, rotation: np.ndarray) -> np.ndarray | None:
        """Finest-level coordinates on the coarse grid, or None if the seam is in view there."""
        if self.config.map_step <= 1:
            return None
        m, x_off = self._frame(rotation)
        lon, colat = self._angles(self._rays_coarse, m)
        jumps = max(np.abs(np.diff(lon, axis=0)).max(initial=0.0), np.abs(np.diff(lon, axis=1)).max(initial=0.0))
        if jumps >= math.pi:
            return None
        return cv2.merge([lon * (self._w0 / TWO_PI) + x_off, colat * (self._h0 / math.pi) - 0.5])

    def _exact(self, rotation: np.ndarray) -> np.ndarray:
        m, x_off = self._frame(rotation)
        lon, colat = self._angles(self._rays_full, m)
        return cv2.merge([lon * (self._w0 / TWO_PI) + x_off, colat * (self._h0 / math.pi) - 0.5])

    def _map(self, rotation: np.ndarray) -> np.ndarray:
        """Finest-level panorama coordinates of every pixel, (height, width, 2) float32."""
        coarse = self._coarse(rotation)
        if coarse is None:
            return self._exact(rotation)
        return cv2.resize(coarse, (self.lens.width, self.lens.height), interpolation=cv2.INTER_LINEAR)

    @staticmethod
    def _angles(rays: np.ndarray, m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        x, y, z = cv2.split(cv2.transform(rays, m))
        rho, lon = cv2.cartToPolar(x, y)
        return lon, cv2.phase(z, rho)

    def map(self, rotation: np.ndarray) -> np.ndarray:
        """The ``cv2.remap`` map (height, width, 2) float32 into the mip atlas for ``rotation``.

        Each pixel's finest-level coordinates times its level's scale plus its level's
        offset. Most pixels (the periphery, and the corners outside the image circle) read
        the coarsest level used, so the coarse grid is scaled by that level's 2^−l before
        upsampling (a power of two: exact, and exactly what scaling after bilinear
        upsampling gives), those pixels need only a constant offset, and the per-pixel
        scale and offset run over the central box of finer levels alone. Bit for bit the
        same map as scaling every pixel, at about half the cost.
        """
        coarse = self._coarse(rotation)
        if coarse is None:
            xy = self._exact(rotation)
            cv2.multiply(xy, self._scale, dst=xy)
            cv2.add(xy, self._offset, dst=xy)
            return xy
        cv2.multiply(coarse, self._base_scale, dst=coarse)
        xy = cv2.resize(coarse, (self.lens.width, self.lens.height), interpolation=cv2.INTER_LINEAR)
        if self._box is None:
            cv2.add(xy, self._base_offset, dst=xy)
            return xy
        y0, y1, x0, x1 = self._box
        inner = np.ascontiguousarray(xy[y0:y1, x0:x1])
        cv2.add(xy, self._base_offset, dst=xy)
        cv2.multiply(inner, self._box_ratio, dst=inner)
        cv2.add(inner, self._box_offset, dst=inner)
        xy[y0:y1, x0:x1] = inner
        return xy

    def render(self, rotation: np.ndarray) -> np.ndarray:
        """The background (uint8, height × width) seen by a camera with world rotation ``rotation``.

        Pixels outside the image circle are black.
        """
        img = cv2.remap(self._atlas, self.map(rotation), None, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        return cv2.bitwise_and(img, self._mask)
