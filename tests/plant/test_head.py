"""The PyBullet head: kinematics, servo, watchdog, clipping, refusal, determinism."""

import hashlib
import math

import numpy as np
import pytest

from escher.services.optics import kinematics as K
from escher.services.optics.lens import LensModel
from escher.services.plant.head import CommandError, Head

LENS = LensModel()
POSES = [
    {"pan": 0.0, "tilt": 0.0, "vergence_left": 0.0, "vergence_right": 0.0},
    {"pan": 0.4, "tilt": -0.3, "vergence_left": -0.2, "vergence_right": 0.35},
    {"pan": -1.2, "tilt": 0.6, "vergence_left": 0.5, "vergence_right": -0.6},
]


@pytest.fixture
def head():
    with Head() as h:
        yield h


@pytest.mark.parametrize("q", POSES)
def test_pybullet_agrees_with_forward_kinematics(head, q):
    head.reset_joints(q)
    for eye in K.EYES:
        pose = head.eye_pose(eye)
        pos, rot = K.eye_pose(head.config, q, eye)
        assert np.abs(pose.position - pos).max() < 1e-7
        assert np.abs(pose.rotation - rot).max() < 1e-6
        assert np.allclose(rot @ rot.T, np.eye(3))


def test_rest_pose_conventions(head):
    left, right = head.eye_pose("left"), head.eye_pose("right")
    assert left.position[1] == pytest.approx(head.config.baseline / 2)
    assert right.position[1] == pytest.approx(-head.config.baseline / 2)
    assert np.allclose(left.rotation[:, 2], [1, 0, 0])  # optical axis forward
    assert np.allclose(left.rotation[:, 0], [0, -1, 0])  # image right = world right
    assert np.allclose(left.rotation[:, 1], [0, 0, -1])  # image down = world down


@pytest.mark.parametrize("q", POSES)
def test_target_on_optical_axis_lands_at_image_centre(head, q):
    head.reset_joints(q)
    for eye in K.EYES:
        pose = head.eye_pose(eye)
        point = pose.position + 1.3 * pose.rotation[:, 2]
        u, v, vis = LENS.project(pose.rotation.T @ (point - pose.position))
        assert vis and abs(u - 239.5) < 1e-6 and abs(v - 239.5) < 1e-6


@pytest.mark.parametrize("alpha_deg", [5.0, 20.0, -35.0])
def test_pan_rotation_moves_far_point_by_alpha(head, alpha_deg):
    """Through PyBullet and through FK: a far horizon point moves by alpha in angle, and in
    general panning by alpha is the same as turning the world by -alpha about the vertical."""
    a = math.radians(alpha_deg)
    horizon = 1e7 * np.array([math.cos(0.3), math.sin(0.3), 0.0])
    anywhere = 1e7 * np.array([0.8, 0.3, 0.5])
    for tilt, far in ((0.0, horizon), (0.25, anywhere)):
        q = {"pan": 0.1, "tilt": tilt, "vergence_left": -0.1, "vergence_right": 0.1}
        q2 = dict(q, pan=q["pan"] + a)
        for eye in K.EYES:
            dirs = []
            for qq, point in ((q, far), (q2, far), (q, K.rot_z(-a) @ far)):
                head.reset_joints(qq)
                pose = head.eye_pose(eye)
                fk_pos, fk_rot = K.eye_pose(head.config, qq, eye)
                d = pose.rotation.T @ (point - pose.position)
                d_fk = fk_rot.T @ (point - fk_pos)
                assert np.allclose(d / np.linalg.norm(d), d_fk / np.linalg.norm(d_fk), atol=1e-6)
                dirs.append(d / np.linalg.norm(d))
            assert np.allclose(dirs[1], dirs[2], atol=1e-6)
            if tilt == 0.0:
                moved = math.degrees(math.acos(np.clip(dirs[0] @ dirs[1], -1, 1)))
                assert moved == pytest.approx(abs(alpha_deg), abs=1e-4)


def test_position_command_reached_by_next_frame(head):
    targets = {"pan": 0.05, "tilt": -0.04, "vergence_left": 0.15, "vergence_right": -0.12}
    for j, v in targets.items():
        head.command_position(j, v)
    head.step_to_frame(1)
    state = head.joint_state()
    for j, v in targets.items():
        assert state[j].q == pytest.approx(v, abs=1e-4), j
        assert not state[j].held
    # A command applied mid-frame (as after the 50 ms delay) is reached by the following frame.
    head.step_to(1 / 30 + 0.05)
    head.command_position("vergence_left", 0.10)
    head.step_to_frame(3)
    assert head.joint_state()["vergence_left"].q == pytest.approx(0.10, abs=1e-4)


def test_position_command_respects_speed_limit(head):
    head.command_position("vergence_left", math.radians(40))
    head.step_to_frame(1)
    reached = math.degrees(head.joint_state()["vergence_left"].q)
    assert reached == pytest.approx(600 * head.frame_tick(1) / 500, rel=0.02)


def test_velocity_command_tracked(head):
    head.command_velocity("pan", 0.5)
    head.step_to(0.1)
    s = head.joint_state()["pan"]
    assert s.qdot == pytest.approx(0.5, rel=1e-3)
    assert s.q == pytest.approx(0.05, rel=0.02)
    assert s.mode == "velocity"


def test_watchdog_holds_joint(head):
    head.command_velocity("vergence_right", 1.0)
    head.step_to(0.19)
    assert not head.joint_state()["vergence_right"].held
    head.step_to(0.21)
    first = head.joint_state()["vergence_right"]
    assert first.held and first.mode == "held"
    head.step_to(0.5)
    later = head.joint_state()["vergence_right"]
    assert later.held and abs(later.q - first.q) < 0.01 and abs(later.qdot) < 1e-3
    assert all(head.joint_state()[j].held for j in ("pan", "tilt", "vergence_left"))  # never commanded


def test_commands_clipped_to_limits(head):
    assert head.command_position("tilt", 3.0) == pytest.approx(math.radians(45))
    assert head.command_velocity("pan", -100.0) == pytest.approx(-math.radians(200))
    head.command_velocity("vergence_left", 10.0)
    head.step_to(0.15)
    assert head.joint_state()["vergence_left"].q <= math.radians(45) + 1e-6


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -float("inf"), "x", None])
def test_non_finite_command_refused(head, bad):
    with pytest.raises(CommandError, match="pan"):
        head.command("pan", "position", bad)
    with pytest.raises(ValueError):
        head.command("elbow", "position", 0.0)
    with pytest.raises(ValueError):
        head.command("pan", "torque", 0.0)


def _trajectory_hash() -> str:
    h = hashlib.sha256()
    with Head() as head:
        rng = np.random.default_rng(7)
        for f in range(1, 40):
            for j in K.JOINTS:
                if rng.random() < 0.5:
                    head.command_position(j, rng.uniform(-0.5, 0.5))
                else:
                    head.command_velocity(j, rng.uniform(-2, 2))
            head.step_to_frame(f)
            for s in head.joint_state().values():
                h.update(np.array([s.q, s.qdot]).tobytes())
    return h.hexdigest()


def test_deterministic_trajectory():
    assert _trajectory_hash() == _trajectory_hash()


def test_the_servos_float_clip_is_numpys_tie_for_tie():
    """The servo clips in plain floats; every result, signed zeros and crossed bounds
    included, is the one np.clip gives, so trajectories stay bit-identical."""
    from escher.services.plant.head import _clip

    rng = np.random.default_rng(3)
    special = [0.0, -0.0, 1.0, -1.0, 2.5]
    for _ in range(20000):
        x, lo, hi = (float(rng.choice(special)) if rng.random() < 0.5 else float(rng.uniform(-3, 3))
                     for _ in range(3))
        want = float(np.clip(np.array([x, 0.5, -0.5, 0.0]), lo, hi)[0])
        got = _clip(x, lo, hi)
        assert got == want and math.copysign(1.0, got) == math.copysign(1.0, want), (x, lo, hi)
