"""Benchmark: median cost of both eyes' image formation per frame.

Run ``python -m escher.services.plant.bench_render --frames 300``. The head sweeps
smoothly (so every frame needs a new ray map) with one point light and one sphere in
view; the median and 95th percentile of ``Renderer.render_eyes`` are printed.
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np

from escher.services.optics.render import Renderer, TargetSpec

from .head import Head


def bench(frames: int = 300) -> tuple[float, float]:
    """Median and p95 cost (ms) of forming both eyes' images, over ``frames`` frames."""
    renderer = Renderer()
    targets = [TargetSpec((1.5, 0.1, 0.2)), TargetSpec((1.0, -0.3, 0.3), radius=0.05)]
    costs = []
    with Head() as head:
        for k in range(frames):
            a = 0.3 * math.sin(2 * math.pi * k / 120)
            head.reset_joints({"pan": a, "tilt": 0.3 * a, "vergence_left": -0.05 + a, "vergence_right": 0.05 + a})
            t0 = time.perf_counter()
            renderer.render_eyes(head, targets)
            costs.append(time.perf_counter() - t0)
    ms = np.array(costs) * 1e3
    return float(np.median(ms)), float(np.percentile(ms, 95))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=300, help="frames to time (default 300)")
    args = parser.parse_args()
    median, p95 = bench(args.frames)
    print(f"both eyes' image formation: median {median:.2f} ms, p95 {p95:.2f} ms per frame")


if __name__ == "__main__":
    main()
