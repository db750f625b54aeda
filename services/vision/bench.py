"""Benchmark: median per-frame cost of vision for both eyes (and with image formation).

Run ``python -m escher.services.vision.bench --frames 300``. The head sweeps (pan and
tilt sinusoids, up to ~60 °/s) while a point light moves, so every frame has
ego-motion, target motion and fresh LK tracking; frames come from the plant's
renderer. Vision's cost is timed on pre-rendered frames (``VisionCore.process`` for
both eyes); the combined figure adds the renderer's own time for the same frames,
to compare with DESIGN.md's 5 ms budget for both eyes' image formation plus vision.
OpenCV runs on one thread (``--threads`` to change), as in NOTES.md's measurements.
"""

from __future__ import annotations

import argparse
import math
import time

import cv2
import numpy as np

from escher.schemas.messages import EYES, Frame
from escher.services.vision.core import VisionConfig, VisionCore
from escher.services.vision.scenes import Scene, light, rest_joints


def sweep_frames(scene: Scene, frames: int, period: float = 1 / 30) -> tuple[list[dict[str, Frame]], list[float]]:
    """Both eyes' frames of a sweeping head and a moving light, and each frame's render cost (s)."""
    out, costs = [], []
    for k in range(frames):
        t = k * period
        q = rest_joints(pan=20 * math.sin(2 * math.pi * 0.5 * t), tilt=5 * math.sin(2 * math.pi * 0.3 * t),
                        vergence_left=-2.0, vergence_right=2.0)
        point = np.array([2.0, 0.3 * math.sin(2 * math.pi * 0.2 * t), 0.13 + 0.1 * math.cos(2 * math.pi * 0.2 * t)])
        t0 = time.perf_counter()
        pair: dict[str, Frame] = {eye: scene.frame(eye, q, [light(point)], t=t, index=k)[0] for eye in EYES}
        costs.append(time.perf_counter() - t0)
        out.append(pair)
    return out, costs


def bench(frames: int = 300, config: VisionConfig | None = None) -> dict[str, float]:
    """Median and p95 (ms) of vision for both eyes per frame, and of render + vision."""
    scene = Scene()
    data, render = sweep_frames(scene, frames)
    cores = {eye: VisionCore(eye, config) for eye in EYES}
    costs = []
    for pair in data:
        t0 = time.perf_counter()
        for eye in EYES:
            cores[eye].process(pair[eye])
        costs.append(time.perf_counter() - t0)
    vision = np.array(costs[1:]) * 1e3  # the first frame has no flow to compute
    both = vision + np.array(render[1:]) * 1e3
    return {"vision_median_ms": float(np.median(vision)), "vision_p95_ms": float(np.percentile(vision, 95)),
            "total_median_ms": float(np.median(both)), "total_p95_ms": float(np.percentile(both, 95))}


def main() -> None:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--frames", type=int, default=300, help="frames to time (default 300)")
    parser.add_argument("--threads", type=int, default=1, help="OpenCV threads (default 1)")
    args = parser.parse_args()
    cv2.setNumThreads(args.threads)
    r = bench(args.frames)
    print(f"vision, both eyes: median {r['vision_median_ms']:.2f} ms, p95 {r['vision_p95_ms']:.2f} ms per frame")
    print(f"image formation + vision, both eyes: median {r['total_median_ms']:.2f} ms, "
          f"p95 {r['total_p95_ms']:.2f} ms per frame (budget 5 ms)")


if __name__ == "__main__":
    main()
