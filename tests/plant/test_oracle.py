"""The oracle: exact lens + kinematics put the target on both optical axes."""

import math

import numpy as np
import pytest

from escher.services.optics.lens import LensModel
from escher.services.optics.truth import head_truth
from escher.services.oracle.gaze import OracleGaze
from escher.services.plant.head import Head
from escher.services.plant.stimuli import Scenario, SmoothLight, make_stimulus

LENS = LensModel()


def observe(head, point):
    tr = head_truth(LENS, head, point)
    return {e: (t.u, t.v) if t.visible else None for e, t in tr.items()}, tr


@pytest.mark.parametrize("point", [(1.2, 0.4, 0.5), (0.6, -0.2, 0.0), (2.0, 0.3, -0.4), (30.0, -5.0, 3.0)])
@pytest.mark.parametrize("pan_share", [0.0, 0.5, 1.0])
def test_solve_point_puts_target_on_both_axes(point, pan_share):
    oracle = OracleGaze(pan_share=pan_share)
    q = oracle.solve(observe_at_rest(point), {"pan": 0.0, "tilt": 0.0, "vergence_left": 0.0, "vergence_right": 0.0})
    with Head() as head:
        head.reset_joints(q)
        _, tr = observe(head, np.array(point))
    for t in tr.values():
        assert t.theta_deg < 1e-3


def observe_at_rest(point):
    with Head() as head:
        return observe(head, np.array(point))[0]


def test_one_eye_only_uses_default_distance():
    oracle = OracleGaze(default_distance_m=1.5)
    q0 = {"pan": 0.0, "tilt": 0.0, "vergence_left": 0.0, "vergence_right": 0.0}
    with Head() as head:
        px, _ = observe(head, np.array([1.5, 0.2, 0.3]))
    q = oracle.solve({"left": px["left"], "right": None}, q0)
    assert q is not None and all(math.isfinite(v) for v in q.values())
    assert oracle.solve({"left": None, "right": None}, q0) is None


def test_closed_loop_tracking_keeps_light_in_fovea():
    """Lockstep-style loop with the 50 ms delay: observe frame k, command at t_k + 50 ms."""
    stim = make_stimulus(Scenario(seed=3, stimulus=SmoothLight(amplitude_deg=15)))
    oracle = OracleGaze(pan_share=0.3)
    worst = []
    pending = []  # (apply time, joint targets)
    with Head() as head:
        for k in range(0, 150):
            t_k = head.frame_tick(k) / head.config.servo_hz
            while pending and pending[0][0] <= t_k:
                t_apply, q = pending.pop(0)
                head.step_to(t_apply)
                for j, v in q.items():
                    head.command_position(j, v)
            head.step_to_frame(k)
            point = np.asarray(stim.targets(head.time)[0].position)
            px, tr = observe(head, point)
            if k >= 30:
                worst.append(max(t.theta_deg for t in tr.values()))
            pending.append((head.time + 0.05, oracle.solve(px, head.positions())))
    assert max(worst) < 2.5  # the fovea is 2.5 deg
