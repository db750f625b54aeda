"""Fig 6 on the toy plant (no Zenoh): pan, carrying one eye, is released while the eye tracks
a pendulum. Pan and the eye see the same image error and only their own encoder; nothing
connects them. Scored with the report's own metric (``score.coordination``)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import toyplant as tp

from escher.services.experiment.score import RunData, coordination
from escher.services.fel.core import FelController, FelParams, JointInput, TargetMotion

FPS = 30


def released(seed: int, release_s: float, seconds: float, **pan: object) -> tuple[dict[str, float], float]:
    """Pan held until ``release_s``, then adaptive; the report's coordination metrics and the
    RMS image error (px) over the last 10 s. The noise is the head's: centroid 0.5 px, flow
    35 px/s."""
    head = tp.PanEye(error_noise_px=0.5, flow_noise_px_s=35.0, seed=seed)
    pan_ctl = FelController(FelParams(joint="pan", learner="radial", seed=seed, **pan), mode="held")  # type: ignore[arg-type]
    pan_ctl.schedule([(int(release_s * FPS), "adaptive")])
    eye_ctl = FelController(FelParams(joint="vergence_right", learner="radial", seed=seed + 1))
    frames = int(seconds * FPS)
    pans, eyes, errors = tp.run_pan_eye(pan_ctl, eye_ctl, tp.pendulum(), frames, head)
    empty: dict = {}
    data = RunData(frames=frames, t=np.arange(frames) / FPS, ecc=empty, horizontal=empty, vertical=empty,
                   visible=empty, label=[], seen=empty, error=empty,
                   q={"pan": pans, "vergence_left": eyes, "vergence_right": eyes},
                   command=empty, u_fb=empty, u_nn=empty, dominance=empty)
    return coordination(data, release_s), float(np.sqrt(np.mean(errors[-10 * FPS:] ** 2)))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_pan_released_early_stops_vibrating_within_ten_seconds(seed):
    # Released 7 s in (the quick run's release), before the eye has finished learning: today's
    # pan, without a lead, learned the pursuit's lag as gain until pan and the gaze vibrated.
    m, rms = released(seed, release_s=7.0, seconds=25.0)
    assert m["transient_s"] <= 10.0, m
    assert m["pan_vibration_last_5s_deg"] < 0.05, m
    assert m["gaze_vibration_last_5s_deg"] < 0.15, m
    assert rms < 10.0, rms


@pytest.mark.parametrize("seed", [0, 3])
def test_released_pan_takes_a_share_of_the_gaze_without_drifting(seed):
    m, rms = released(seed, release_s=20.0, seconds=50.0)
    assert m["transient_s"] == 0.0, m  # no period of vibration at all
    assert m["pan_share_of_gaze"] >= 0.2, m  # today's pan ignored the error and stood still
    assert m["null_space_drift_deg"] <= 5.0, m
    assert rms < 10.0, rms


def test_a_pan_vibration_does_not_pass_through_the_motion_estimate():
    # An alternation between even and odd frames riding on steady motion (pan vibrating
    # against the eyes shows in each eye's estimate of where the target is for it): the
    # estimate is the steady motion alone, not 1.7 times the alternation on top of it.
    m = TargetMotion(window=5, horizon=2.0)
    est = [m.add(k, 0.01 * k + 1e-4 * (-1) ** k) for k in range(12)]
    assert est[-1] == pytest.approx(0.01, rel=1e-6)
    # An alternation that dominates the window is no motion at all.
    m.reset()
    assert [m.add(k, 0.001 * k + 0.01 * (-1) ** k) for k in range(8)][-1] == 0.0


def test_pan_follows_the_target_flow_with_its_velocity_reflex_and_the_eyes_do_not():
    # Zero error, the target moving at 600 px/s in the image: pan's command leads it over the
    # loop delay at the velocity reflex's gain; an eye (which leads with its own estimate) not.
    flow = 600.0
    for joint, expect in (("pan", True), ("vergence_right", False)):
        ctl = FelController(FelParams(joint=joint, learner="radial"))
        for k in range(3):
            step = ctl.step(JointInput(frame=k, t=k / FPS, seen=True, error=(0.0, 0.0), flow=(flow, 0.0), q=0.1))
        p = ctl.params
        moved = step.value - 0.1
        if expect:
            assert moved == pytest.approx(p.sign * p.velocity_gain * flow * p.delay_frames / FPS)
        else:
            assert moved == 0.0
    assert not FelParams(joint="pan").flow_reflex  # the paper's scheme is left as it was


def test_pans_learned_gain_may_weaken_its_reflex_but_never_outdo_it():
    ctl = FelController(FelParams(joint="pan", learner="radial"))
    for _ in range(200):  # the reflex says "more" every time (a pursuit's lag, say)
        _, cache = ctl.net.forward(-100.0, 100.0)
        ctl.net.learn(cache, 1e-2)
    assert ctl.net.w.max() <= 1e-15 and ctl.net.gain(100.0) == pytest.approx(0.0, abs=1e-12)
    eye = FelController(FelParams(joint="vergence_right", learner="radial"))
    for _ in range(200):
        _, cache = eye.net.forward(-100.0, 100.0)
        eye.net.learn(cache, 1e-2)
    assert eye.net.gain(100.0) > eye.params.gain  # an eye's gain is the lens's to learn


def test_flow_reflex_and_gain_ceiling_defaults():
    pan, eye = FelParams(joint="pan", learner="radial"), FelParams(joint="vergence_left", learner="radial")
    assert (pan.flow_reflex, pan.learned_gain_max) == (True, 0.0)
    assert (eye.flow_reflex, eye.learned_gain_max) == (False, None)
    paper_pan = FelParams(joint="pan")
    assert (paper_pan.flow_reflex, paper_pan.learned_gain_max) == (False, None)
    assert FelParams(joint="pan", learner="radial", flow_reflex=False, learned_gain_max=2.0).learned_gain_max == 2.0
    assert math.isfinite(FelController(FelParams(joint="pan", learner="radial")).net.ceiling)
    with pytest.raises(ValueError, match="radial learner"):
        FelParams(joint="pan", flow_reflex=True)
