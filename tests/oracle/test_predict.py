"""The delay-compensated oracle: a prediction of the target over the loop delay.

No Zenoh: the predictor and the oracle's core are driven directly, the target's pixels
computed from the exact lens and kinematics (as the plant's ground truth is).
"""

import argparse

import numpy as np
import pytest

from escher.errors import ConfigError
from escher.schemas.messages import EYES, JOINTS, EyeTruth, GroundTruth
from escher.service import build_parser
from escher.services.optics.kinematics import HeadConfig, eye_pose
from escher.services.optics.lens import LensModel
from escher.services.optics.truth import eye_truth
from escher.services.oracle import service as oracle_service
from escher.services.oracle.gaze import OracleGaze
from escher.services.oracle.predict import TargetPredictor
from escher.services.oracle.service import OracleJoint

LENS, CONFIG = LensModel(), HeadConfig()
Q0 = {"pan": 0.05, "tilt": -0.03, "vergence_left": 0.02, "vergence_right": -0.04}
START = np.array([1.4, -0.15, 0.25])
VELOCITY = np.array([-0.05, 0.6, -0.2]) / 30.0  # m per frame (≈ 0.64 m/s)


ACCELERATION = np.array([0.02, -4.0, 1.0]) / 900.0  # m per frame² (≈ 4 m/s², a pendulum's at its ends)


def moving(k: float) -> np.ndarray:
    return START + VELOCITY * k


def swinging(k: float) -> np.ndarray:
    return START + VELOCITY * k + 0.5 * ACCELERATION * k**2


def truth(frame: int, point: np.ndarray | None, q: dict[str, float] = Q0, eyes=EYES) -> GroundTruth:
    """The plant's ground truth of ``point`` at joint angles ``q``; only ``eyes`` see it."""
    seen = {}
    for eye in EYES:
        if point is None:
            continue
        pos, rot = eye_pose(CONFIG, q, eye)
        tr = eye_truth(LENS, pos, rot, point)
        seen[eye] = EyeTruth(visible=eye in eyes, horizontal=np.radians(tr.horizontal_deg),
                             vertical=np.radians(tr.vertical_deg), eccentricity=np.radians(tr.theta_deg),
                             distance=tr.distance, pixel=(tr.u, tr.v) if eye in eyes else None)
    return GroundTruth(t=frame / 30, frame=frame, present=point is not None,
                       position=None if point is None else tuple(point), eyes=seen, joints=dict(q))


# ------------------------------------------------------------------------------ predictor


@pytest.mark.parametrize("order", [1, 2])
def test_constant_velocity_is_predicted_exactly_lead_frames_ahead(order):
    pred = TargetPredictor(order, frames=6, lead=2)
    errors = [np.linalg.norm(pred.update(k, moving(k)) - moving(k + 2)) for k in range(20)]
    assert errors[0] == pytest.approx(np.linalg.norm(2 * VELOCITY))  # one point: no velocity yet
    assert max(errors[1:]) < 1e-12
    assert pred.points == 6 and pred.resets == 0


def test_constant_acceleration_is_predicted_exactly_by_the_acceleration_fit_only():
    accel, velocity = TargetPredictor(2, frames=5, lead=2), TargetPredictor(1, frames=3, lead=2)
    err_a = [np.linalg.norm(accel.update(k, swinging(k)) - swinging(k + 2)) for k in range(20)]
    err_v = [np.linalg.norm(velocity.update(k, swinging(k)) - swinging(k + 2)) for k in range(20)]
    assert max(err_a[2:]) < 1e-12  # three points determine a parabola
    # A line through frames k-2..k evaluated at k+2 misses a parabola by 25/6 a (frame units).
    assert err_v[-1] == pytest.approx(25 / 6 * np.linalg.norm(ACCELERATION), rel=1e-9)
    assert accel.resets == velocity.resets == 0


@pytest.mark.parametrize("order, frames", [(1, 3), (2, 5)])
def test_the_default_history_is_the_shortest_that_averages(order, frames):
    assert TargetPredictor(order).frames == frames


def test_the_fit_averages_noise_instead_of_differencing_it():
    rng = np.random.default_rng(0)
    noisy = [moving(k) + rng.normal(0, 0.003, 3) for k in range(400)]
    errors = {}
    for n in (2, 8):
        pred = TargetPredictor(1, frames=n, lead=2, jump_m=1.0)
        errors[n] = np.sqrt(np.mean([np.sum((pred.update(k, noisy[k]) - moving(k + 2)) ** 2)
                                     for k in range(400)][10:]))
    assert errors[8] < 0.5 * errors[2]


def test_gaps_leave_fewer_points_and_the_prediction_stays_exact():
    pred = TargetPredictor(1, frames=6, lead=2)
    for k in (0, 1, 4, 5, 9):  # frames 2, 3, 6–8 missing (late or dropped parts)
        aim = pred.update(k, moving(k))
    assert np.linalg.norm(aim - moving(11)) < 1e-12
    assert pred.points == 3  # frames 4, 5 and 9: those within 6 frames of 9


def test_a_jump_starts_the_history_over():
    pred = TargetPredictor(1, frames=6, lead=2, jump_m=0.1)
    for k in range(10):
        pred.update(k, moving(k))
    elsewhere = moving(10) + np.array([0.0, 0.5, 0.0])  # a new target (a flash) 0.5 m away
    aim = pred.update(10, elsewhere)
    assert pred.resets == 1 and pred.points == 1
    assert np.array_equal(aim, elsewhere)  # no velocity carried over from the old target


def test_fast_smooth_motion_is_not_taken_for_a_jump():
    pred = TargetPredictor(1, frames=6, lead=2, jump_m=0.1)
    fast = np.array([0.0, 2.5, 0.0]) / 30  # 2.5 m/s: 83 mm a frame, a predicted motion
    for k in range(30):
        pred.update(k, START + fast * k)
    assert pred.resets == 0


def test_unseen_monocular_and_restarted_frames_start_over():
    pred = TargetPredictor(1, frames=6, lead=2)
    for k in range(5):
        pred.update(k, moving(k))
    assert pred.update(5, None) is None and pred.points == 0  # unseen: hold
    for k in range(6, 10):
        pred.update(k, moving(k))
    guess = moving(10) + np.array([0.3, 0.0, 0.0])  # one eye: depth is a guess
    assert np.array_equal(pred.update(10, guess, binocular=False), guess) and pred.points == 0
    for k in range(11, 15):
        pred.update(k, moving(k))
    aim = pred.update(0, moving(0))  # frame numbers went back: a new run
    assert pred.points == 1 and np.array_equal(aim, moving(0))
    assert pred.resets == 3


@pytest.mark.parametrize("kwargs", [{"frames": 1}, {"order": 2, "frames": 2}, {"order": 3},
                                    {"lead": -1.0}, {"jump_m": 0.0}])
def test_bad_parameters_are_refused(kwargs):
    with pytest.raises(ValueError):
        TargetPredictor(**kwargs)


# ------------------------------------------------------------------------------ the oracle's core


def commands(core_by_joint: dict[str, OracleJoint], frame: int, point) -> dict[str, float]:
    return {j: core.on_truth(truth(frame, point)).value for j, core in core_by_joint.items()}


@pytest.mark.parametrize("predict", ["velocity", "acceleration"])
def test_predictive_oracle_aims_at_the_judged_frame_and_the_plain_one_lags_by_velocity_times_lead(predict):
    """The judged frame is k + 2: the first that shows the effect of frame k's command."""
    gaze = OracleGaze()
    plain = {j: OracleJoint(j) for j in JOINTS}
    predictive = {j: OracleJoint(j, predict=predict, predict_frames=6) for j in JOINTS}
    for k in range(12):
        got_plain, got_pred = commands(plain, k, moving(k)), commands(predictive, k, moving(k))
    judged = gaze.solve_point(moving(13), Q0)  # where the joints should be on frame 11 + 2
    seen = gaze.solve_point(moving(11), Q0)
    for j in JOINTS:
        lag = judged[j] - seen[j]  # velocity × lead, in joint angle
        assert abs(lag) > 2e-3  # the target moves ≥ 0.1° per frame in every joint
        assert got_plain[j] == pytest.approx(seen[j], abs=1e-9)
        assert got_plain[j] - judged[j] == pytest.approx(-lag, rel=1e-6)
        assert abs(got_pred[j] - judged[j]) < 1e-8


@pytest.mark.parametrize("predict", ["velocity", "acceleration"])
def test_predictive_oracle_holds_when_unseen_and_aims_as_seen_after_a_jump(predict):
    core = OracleJoint("vergence_right", predict=predict)
    gaze = OracleGaze()
    for k in range(8):
        core.on_truth(truth(k, moving(k)))
    assert core.on_truth(truth(8, None)).kind == "hold"
    for k in range(9, 15):
        core.on_truth(truth(k, moving(k)))
    flash = np.array([1.2, 0.5, 0.4])
    cmd = core.on_truth(truth(15, flash))
    assert core.predictor.resets == 2
    assert cmd.value == pytest.approx(gaze.solve_point(flash, Q0)["vergence_right"], abs=1e-9)


def test_default_oracle_is_the_plain_closed_form_solution():
    """``--predict none`` (the default) answers exactly what OracleGaze.solve does."""
    gaze = OracleGaze()
    core = OracleJoint("pan")
    assert core.predictor is None
    for k in range(6):
        msg = truth(k, moving(k), eyes=EYES if k != 3 else ("left",))
        pixels = {e: msg.eyes[e].pixel for e in EYES}
        assert core.on_truth(msg).value == gaze.solve(pixels, Q0)["pan"]


# ------------------------------------------------------------------------------ flags


def parse(*argv: str) -> argparse.Namespace:
    return build_parser("oracle", oracle_service).parse_args(["--joint", "pan", *argv])


def test_flags_default_to_the_plain_oracle_and_set_the_predictor():
    assert oracle_service.core_from_args(parse()).predictor is None
    core = oracle_service.core_from_args(parse("--predict", "acceleration", "--predict-frames", "8",
                                               "--predict-lead", "2.5", "--predict-jump", "0.2"))
    p = core.predictor
    assert (p.order, p.frames, p.lead, p.jump_m) == (2, 8, 2.5, 0.2)
    p = oracle_service.core_from_args(parse("--predict", "velocity")).predictor
    assert (p.order, p.frames, p.lead, p.jump_m) == (1, 3, 2.0, 0.1)


def test_a_history_too_short_for_the_fit_is_a_config_error():
    with pytest.raises(ConfigError, match="at least 3 frames"):
        oracle_service.core_from_args(parse("--predict", "acceleration", "--predict-frames", "2"))


@pytest.mark.parametrize("argv, expected", [
    (("--predict", "kalman"), "invalid choice"),
    (("--predict-frames", "1"), "an integer number of frames >= 2"),
    (("--predict-frames", "six"), "an integer number of frames >= 2"),
    (("--predict-lead", "-1"), "a number of frames >= 0"),
    (("--predict-lead", "nan"), "a number of frames >= 0"),
    (("--predict-jump", "0"), "a positive number"),
])
def test_bad_flags_get_one_line(argv, expected, capsys):
    with pytest.raises(SystemExit) as exit_:
        parse(*argv)
    assert exit_.value.code == 2
    err = capsys.readouterr().err
    assert expected in err and "Traceback" not in err


# ------------------------------------------------------------------------------ the service


def test_the_service_runs_the_predictive_oracle_its_flags_describe():
    """The real ``run()`` on the in-memory bus: commands aim at frame k + 2, the config says how."""
    from robustness.fuzz_harness import Running

    from escher.schemas import codec, keys
    from escher.schemas.messages import JointCommand

    args = parse("--input", "truth", "--predict", "acceleration")
    svc = Running("oracle-pan", "predict", lambda node: oracle_service.run(node, args))
    got: list[JointCommand] = []
    svc.subscribe(keys.command("pan"), lambda _k, p: got.append(codec.decode(p, JointCommand)))
    for k in range(12):
        svc.put(keys.TRUTH, codec.encode(truth(k, moving(k))))
    reply = svc.config()
    assert [c.frame for c in got] == list(range(12))
    assert abs(got[-1].value - OracleGaze().solve_point(moving(13), Q0)["pan"]) < 1e-8
    assert reply.params["predict"] == "acceleration" and reply.params["predict_frames"] == 5
    assert reply.params["predict_lead"] == 2.0 and reply.params["predict_resets"] == 0
    assert svc.stop() == 0
