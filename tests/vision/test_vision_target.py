"""Target finding on the plant's frames: sub-pixel centroid in the fovea, detection in the
whole 120° field, nothing reported when nothing bright is in view."""

from __future__ import annotations

import math

import numpy as np
import pytest

from escher.services.vision.core import VisionCore
from escher.services.vision.scenes import Scene, light, rest_joints
from escher.services.vision.target import find_target

Q = rest_joints(vergence_left=-3.0, vergence_right=3.0)


def _polar(rng: np.random.Generator, r_max: float, n: int, r_min: float = 0.0) -> list[tuple[float, float]]:
    """n directions (azimuth, elevation) degrees spread evenly over a disc or annulus."""
    r = np.sqrt(rng.uniform(r_min**2, r_max**2, n))
    a = rng.uniform(0, 2 * math.pi, n)
    return list(zip(r * np.cos(a), r * np.sin(a), strict=True))


@pytest.mark.parametrize("eye", ["left", "right"])
def test_pin_point_centroid_within_0_3_px_anywhere_in_the_fovea(scene: Scene, eye: str):
    rng = np.random.default_rng(7)
    errors = []
    for az, el in _polar(rng, 2.5, 60):
        img, truth = scene.image(eye, Q, [light(scene.point_at(eye, Q, az, el, distance=1.5))])
        blob = find_target(img, 200, soft=30.0)
        assert blob is not None and truth.pixel is not None
        errors.append(math.hypot(blob.x - truth.pixel[0], blob.y - truth.pixel[1]))
    assert max(errors) < 0.3, f"worst foveal centroid error {max(errors):.3f} px"
    # Measured when written: worst 0.15 px, median ~0.05 px.


def test_detected_anywhere_in_the_120_degree_field(scene: Scene):
    rng = np.random.default_rng(8)
    core = VisionCore("left")
    for az, el in _polar(rng, 59.0, 60, r_min=2.5):
        frame, truth = scene.frame("left", Q, [light(scene.point_at("left", Q, az, el))], t=0.0, index=0)
        core.reset()
        obs = core.process(frame)
        assert obs.seen and obs.centroid is not None and truth.pixel is not None, (az, el)
        err = math.hypot(obs.centroid[0] - truth.pixel[0], obs.centroid[1] - truth.pixel[1])
        assert err < 0.5, f"at ({az:.1f}, {el:.1f}) deg the centroid is {err:.2f} px off"


def test_error_is_centroid_minus_the_lens_centre(scene: Scene):
    frame, _ = scene.frame("left", Q, [light(scene.point_at("left", Q, 10.0, -4.0))], t=0.0, index=3)
    obs = VisionCore("left").process(frame)
    cx, cy = scene.lens.center
    assert obs.centroid is not None and obs.error_deg is not None
    assert obs.error == pytest.approx((obs.centroid[0] - cx, obs.centroid[1] - cy))
    assert obs.error[0] > 0 and obs.error[1] < 0  # right of and above the centre
    assert obs.error_deg[0] == pytest.approx(10.0, abs=0.05)
    assert obs.frame == 3 and obs.t == 0.0


def test_nothing_bright_in_view_is_unseen(scene: Scene):
    frame, _ = scene.frame("left", Q, [], t=0.0, index=0)
    obs = VisionCore("left").process(frame)
    assert not obs.seen and obs.centroid is None and obs.error == (0.0, 0.0)


def test_a_bright_disc_is_found_at_its_centre(scene: Scene):
    point = scene.point_at("left", Q, 6.0, 3.0, distance=1.0)
    img, truth = scene.image("left", Q, [light(point, radius=0.02)])
    blob = find_target(img, 200, soft=30.0)
    assert blob is not None and truth.pixel is not None and blob.area > 50
    # The lens stretches a disc off-axis, so its centroid is near, not on, the projected centre.
    assert math.hypot(blob.x - truth.pixel[0], blob.y - truth.pixel[1]) < 2.0


def test_the_brightest_of_two_blobs_wins(scene: Scene):
    dim = light(scene.point_at("left", Q, -8.0, 0.0), intensity=215.0)
    bright = light(scene.point_at("left", Q, 8.0, 0.0))
    img, _ = scene.image("left", Q, [dim, bright])
    blob = find_target(img, 200, soft=30.0)
    cx = scene.lens.center[0]
    assert blob is not None and blob.x > cx
