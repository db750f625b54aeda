"""Image formation against the analytic projection; background; determinism."""

import hashlib
import math

import numpy as np
import pytest

from escher.services.optics.panorama import BackgroundConfig
from escher.services.optics.render import RenderConfig, Renderer, TargetSpec
from escher.services.optics.truth import head_truth
from escher.services.plant.head import Head

POSE = {"pan": 0.1, "tilt": 0.05, "vergence_left": -0.05, "vergence_right": 0.05}


@pytest.fixture(scope="module")
def renderer():
    return Renderer()


@pytest.fixture
def head():
    with Head() as h:
        h.reset_joints(POSE)
        yield h


def centroid(img, u, v, threshold=200, half=6):
    x0, y0 = int(round(u)) - half, int(round(v)) - half
    patch = img[y0 : y0 + 2 * half + 1, x0 : x0 + 2 * half + 1].astype(float) - threshold
    patch[patch < 0] = 0
    yy, xx = np.mgrid[y0 : y0 + 2 * half + 1, x0 : x0 + 2 * half + 1]
    return (patch * xx).sum() / patch.sum(), (patch * yy).sum() / patch.sum()


def point_in_eye(head, eye, h_deg, v_deg, dist):
    """World point at camera-frame angles (h right, v down) and distance from ``eye``."""
    pose = head.eye_pose(eye)
    h, v = math.radians(h_deg), math.radians(v_deg)
    d = np.array([math.cos(v) * math.sin(h), math.sin(v), math.cos(v) * math.cos(h)])
    return pose.position + dist * (pose.rotation @ d)


def test_image_format(renderer, head):
    imgs = renderer.render_eyes(head)
    for img in imgs.values():
        assert img.shape == (480, 480) and img.dtype == np.uint8
        assert img[0, 0] == 0 and img[240, 240] > 0  # outside / inside the image circle
        assert img.max() <= renderer.config.background.high


@pytest.mark.parametrize("h_deg,v_deg", [(0.0, 0.0), (0.7, -0.4), (-1.6, 1.1), (2.0, 1.3), (0.33, 0.21)])
def test_point_light_centroid_matches_projection_in_fovea(renderer, head, h_deg, v_deg):
    point = point_in_eye(head, "left", h_deg, v_deg, 1.5)
    truth = head_truth(renderer.lens, head, point)
    imgs = renderer.render_eyes(head, [TargetSpec(tuple(point))])
    for eye in ("left", "right"):
        t = truth[eye]
        assert t.visible
        cu, cv = centroid(imgs[eye], t.u, t.v)
        assert math.hypot(cu - t.u, cv - t.v) < 0.5, (eye, cu - t.u, cv - t.v)
    assert truth["left"].horizontal_deg == pytest.approx(h_deg, abs=1e-9)
    assert truth["left"].vertical_deg == pytest.approx(v_deg, abs=1e-9)


@pytest.mark.parametrize("h_deg,v_deg", [(30.0, 0.0), (-25.0, 20.0), (10.0, -45.0)])
def test_point_light_detected_in_periphery(renderer, head, h_deg, v_deg):
    point = point_in_eye(head, "right", h_deg, v_deg, 2.0)
    t = head_truth(renderer.lens, head, point)["right"]
    img = renderer.render_eyes(head, [TargetSpec(tuple(point))])["right"]
    peak = np.unravel_index(np.argmax(img), img.shape)
    assert img.max() >= 250
    assert math.hypot(peak[1] - t.u, peak[0] - t.v) <= 2.0  # somewhere on the saturated core
    cu, cv = centroid(img, t.u, t.v)
    assert math.hypot(cu - t.u, cv - t.v) < 0.5


def test_stimulus_outside_field_is_unseen_not_wrapped(renderer, head):
    background = renderer.render_eyes(head)
    for h_deg in (61.0, 90.0, 150.0, 180.0):
        point = point_in_eye(head, "left", h_deg, 0.0, 1.5)
        truth = head_truth(renderer.lens, head, point)["left"]
        assert not truth.visible and math.isnan(truth.u)
        img = renderer.render_eyes(head, [TargetSpec(tuple(point), radius=0.01)])["left"]
        assert np.array_equal(img, background["left"])


def test_sphere_apparent_size(renderer, head):
    # A sphere of angular radius 1 deg on the axis: perspective fovea, radius f0 tan(1 deg) px.
    pose = head.eye_pose("left")
    dist = 1.0
    radius = dist * math.sin(math.radians(1.0))
    point = pose.position + dist * pose.rotation[:, 2]
    img = renderer.render(pose.position, pose.rotation, [TargetSpec(tuple(point), radius=radius, intensity=255)])
    row = img[240, :] >= 254
    width = row.sum()
    expected = 2 * renderer.lens.f0 * math.tan(math.radians(1.0))
    assert width == pytest.approx(expected, abs=2.0)


def test_background_moves_with_eye_rotation_only(renderer, head):
    pose = head.eye_pose("left")
    a = renderer.render(pose.position, pose.rotation)
    b = renderer.render(pose.position + np.array([0.5, 0.2, 0.1]), pose.rotation)
    assert np.array_equal(a, b)  # at infinity
    head.reset_joints(dict(POSE, vergence_left=-0.04))
    c = renderer.render_eyes(head)["left"]
    assert np.mean(np.abs(c.astype(int) - a)) > 1.0


def test_coarse_map_agrees_with_exact_map(renderer):
    exact = Renderer(config=RenderConfig(background=BackgroundConfig(map_step=1)), texture=None)
    with Head() as h:
        h.reset_joints(POSE)
        rot = h.eye_pose("left").rotation
    a = renderer.background._map(rot)
    b = exact.background._map(rot)
    inside = renderer.background._mask > 0
    assert np.abs(a - b)[inside].max() < 0.5  # finest-level texels (0.1 deg)


def test_high_gaze_falls_back_and_renders(renderer):
    with Head() as h:
        h.reset_joints({"pan": 0.0, "tilt": math.radians(45), "vergence_left": 0.3, "vergence_right": 0.0})
        img = renderer.render_eyes(h)["left"]
    assert img[240, 240] > 0 and img.std() > 5


def _frames_hash(renderer) -> str:
    h = hashlib.sha256()
    with Head() as head:
        for f in range(1, 8):
            head.command_position("pan", 0.02 * f)
            head.command_velocity("vergence_left", 0.3)
            head.step_to_frame(f)
            imgs = renderer.render_eyes(head, [TargetSpec((1.5, 0.05, 0.15)), TargetSpec((1.0, -0.2, 0.3), 0.04)])
            for img in imgs.values():
                h.update(img.tobytes())
    return h.hexdigest()


def test_frames_deterministic(renderer):
    assert _frames_hash(renderer) == _frames_hash(Renderer())
