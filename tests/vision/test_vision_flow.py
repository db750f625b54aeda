"""Self-motion removal and target flow on the plant's frames, against the exact truth.

Truth of the target's own image velocity: where the target is now minus where the
world point that was under it one frame earlier is now, per second (see
``scenes.own_image_velocity``); with a still head that is plain image velocity.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable

import numpy as np
import pytest

from escher.schemas.messages import TargetObservation
from escher.services.vision.core import VisionCore
from escher.services.vision.scenes import (
    Scene,
    Truth,
    light,
    own_image_velocity,
    rest_joints,
)

DT = 1 / 30
Joints = Callable[[float], dict[str, float]]
Target = Callable[[float], np.ndarray | None]


def run(scene: Scene, joints: Joints, target: Target, frames: int, eye: str = "left",
        core: VisionCore | None = None) -> list[tuple[TargetObservation, Truth, tuple[float, float] | None]]:
    """Observations, truths and true own image velocities of a scripted run."""
    core = core or VisionCore(eye)
    out, prev = [], None
    for k in range(frames):
        t = k * DT
        p = target(t)
        frame, truth = scene.frame(eye, joints(t), [light(p)] if p is not None else [], t=t, index=k)
        obs = core.process(frame)
        own = own_image_velocity(scene.lens, prev, truth, DT) if prev is not None else None
        out.append((obs, truth, own))
        prev = truth
    return out


def panning(amplitude_deg: float = 20.0, hz: float = 0.5) -> Joints:
    """Pan (and a little tilt) sinusoids: up to 2π·A·f ≈ 63 °/s of pan by default."""
    return lambda t: rest_joints(pan=amplitude_deg * math.sin(2 * math.pi * hz * t),
                                 tilt=0.25 * amplitude_deg * math.sin(2 * math.pi * 0.6 * hz * t))


def still(t: float) -> dict[str, float]:
    return rest_joints()


def fixed_point(scene: Scene, az: float, el: float, distance: float) -> Target:
    p = scene.point_at("left", rest_joints(), az, el, distance=distance)
    return lambda t: p


def test_stationary_target_while_the_head_pans_has_near_zero_corrected_flow(scene: Scene):
    # Far away, so the eyes' translation (they sit off the pan axis) gives no parallax.
    rows = run(scene, panning(), fixed_point(scene, 1.0, -0.5, distance=50.0), frames=40)
    ego = [math.hypot(*o.ego_flow) for o, _, _ in rows[1:]]
    residual = [math.hypot(*o.target_flow) for o, _, _ in rows[1:]]
    assert max(ego) > 900.0  # the head really moves: ~1000 px/s of self-motion at the fovea
    assert all(o.seen for o, _, _ in rows)
    # Measured when written: worst 7.3 px/s (0.25 px/frame; 10-12 px/s over other seeds and
    # 60 frames), mean 3.4 px/s, against up to 1125 px/s of self-motion: under 1 %.
    assert max(residual) < 20.0, f"worst corrected flow {max(residual):.1f} px/s"
    assert float(np.mean(residual)) < 8.0
    assert min(o.inlier_ratio for o, _, _ in rows[1:]) > 0.6


def test_uncorrected_flow_would_be_the_ego_flow(scene: Scene):
    """The baseline: without self-motion removal the stationary target would move ~ego px/s."""
    rows = run(scene, panning(), fixed_point(scene, 1.0, -0.5, distance=50.0), frames=12)
    raw, corrected = [], []
    for (o0, _, _), (o1, _, _) in itertools.pairwise(rows[1:]):
        assert o0.centroid is not None and o1.centroid is not None
        raw.append(math.hypot(o1.centroid[0] - o0.centroid[0], o1.centroid[1] - o0.centroid[1]) / DT)
        corrected.append(math.hypot(*o1.target_flow))
    assert float(np.mean(raw)) > 50 * float(np.mean(corrected))


def test_ego_flow_at_the_centre_matches_the_true_rotation(scene: Scene):
    rows = run(scene, panning(), lambda t: None, frames=25)
    lens = scene.lens
    cx, cy = lens.center
    for (_, t0, _), (obs, t1, _) in itertools.pairwise(rows):
        u, v, _ = lens.project(t1.rotation.T @ t0.rotation @ np.array([0.0, 0.0, 1.0]))
        true = ((float(u) - cx) / DT, (float(v) - cy) / DT)
        err = math.hypot(obs.ego_flow[0] - true[0], obs.ego_flow[1] - true[1])
        assert err < 0.02 * math.hypot(*true) + 6.0, (obs.frame, obs.ego_flow, true)


@pytest.mark.parametrize("az0, speed", [(-1.5, 10.0), (4.0, 12.0), (25.0, 40.0)])
def test_moving_target_with_a_still_head_matches_the_true_flow_within_10_percent(scene: Scene, az0: float,
                                                                                   speed: float):
    """Foveal, parafoveal and peripheral sweeps (deg, deg/s): ~180, ~90 and ~105 px/s.
    Measured when written: worst 3.3 %, 8.5 % and 5.5 % (centroid noise, ~0.1 px a frame)."""
    def target(t: float) -> np.ndarray:
        return scene.point_at("left", rest_joints(), az0 + speed * t, 0.3 * speed * t, distance=2.0)

    rows = run(scene, still, target, frames=15)
    for obs, _, own in rows[2:]:
        assert own is not None
        err = math.hypot(obs.target_flow[0] - own[0], obs.target_flow[1] - own[1])
        assert err < 0.10 * math.hypot(*own), (obs.frame, obs.target_flow, own)
        assert math.hypot(*obs.ego_flow) < 2.0  # a still head has no self-motion


def test_moving_target_while_the_head_pans_gives_the_targets_own_motion(scene: Scene):
    def target(t: float) -> np.ndarray:  # 8 deg/s up and to the right, in the fovea and parafovea
        return scene.point_at("left", rest_joints(), -1.0 + 8.0 * t, -6.0 * t + 0.5, distance=50.0)

    def joints(t: float) -> dict[str, float]:  # the head follows roughly, with a sway on top
        return rest_joints(pan=-6.0 * t + 4.0 * math.sin(2 * math.pi * 0.7 * t),
                           tilt=4.0 * t + 2.0 * math.sin(2 * math.pi * 0.4 * t))

    rows = run(scene, joints, target, frames=24)
    ratios = []
    for obs, _, own in rows[2:]:
        assert own is not None and obs.seen
        err = math.hypot(obs.target_flow[0] - own[0], obs.target_flow[1] - own[1])
        speed = math.hypot(*own)  # ~170 px/s, against ~270 px/s of self-motion
        # 3 px/s is the floor of two centroids ~0.1 px apart at 30 Hz.
        assert err < 0.10 * speed + 3.0, (obs.frame, obs.target_flow, own)
        ratios.append(err / speed)
    # Measured when written: worst 5.1 %, mean 2.9 % of the target's own motion.
    assert float(np.mean(ratios)) < 0.05


def test_target_leaving_the_field_is_reported_unseen(scene: Scene):
    def target(t: float) -> np.ndarray:  # from 50 deg outwards at 60 deg/s, past the 60 deg edge
        return scene.point_at("left", rest_joints(), 50.0 + 60.0 * t, 0.0, distance=2.0)

    rows = run(scene, still, target, frames=12)
    for obs, truth, _ in rows:
        ecc = math.degrees(math.acos(min(1.0, float((truth.rotation.T @ (truth.target - truth.position))[2]
                                                    / np.linalg.norm(truth.target - truth.position)))))
        if ecc < 59.0:
            assert obs.seen, (obs.frame, ecc)
        elif ecc > 60.5:
            assert not obs.seen and obs.target_flow == (0.0, 0.0), (obs.frame, ecc)
    assert rows[0][0].seen and not rows[-1][0].seen


@pytest.mark.parametrize("speed", [120.0, 240.0])
def test_fast_pans_are_still_measured(scene: Scene, speed: float):
    """Up to 8 deg a frame (the plant's pan limit is 200 deg/s): LK's 3-level pyramid still
    tracks the periphery and the fovea's features are rejected as outliers."""
    rows = run(scene, lambda t: rest_joints(pan=speed * t - 20.0), lambda t: None, frames=6)
    lens = scene.lens
    cx, cy = lens.center
    for (_, t0, _), (obs, t1, _) in itertools.pairwise(rows):
        u, v, _ = lens.project(t1.rotation.T @ t0.rotation @ np.array([0.0, 0.0, 1.0]))
        true = ((float(u) - cx) / DT, (float(v) - cy) / DT)
        assert math.hypot(obs.ego_flow[0] - true[0], obs.ego_flow[1] - true[1]) < 0.02 * math.hypot(*true)


@pytest.mark.parametrize("speed", [400.0, 600.0])
def test_faster_motion_is_measured_right_or_reported_unmeasured(scene: Scene, speed: float):
    """13-20 deg a frame (eye saccades) is at or beyond LK's reach: the frames that still fit
    are right, the others say so (inlier ratio 0, no self-motion) instead of guessing.
    Measured when written: 400 deg/s fits (within 0.5 %), 500 and 600 deg/s do not."""
    rows = run(scene, lambda t: rest_joints(pan=speed * t - 20.0), lambda t: None, frames=6)
    lens = scene.lens
    cx, cy = lens.center
    for (_, t0, _), (obs, t1, _) in itertools.pairwise(rows):
        u, v, _ = lens.project(t1.rotation.T @ t0.rotation @ np.array([0.0, 0.0, 1.0]))
        true = ((float(u) - cx) / DT, (float(v) - cy) / DT)
        if obs.inlier_ratio == 0.0:
            assert obs.ego_flow == (0.0, 0.0)
        else:
            assert math.hypot(obs.ego_flow[0] - true[0], obs.ego_flow[1] - true[1]) < 0.02 * math.hypot(*true)
