"""The FEL controller core on a delayed, lens-nonlinear one-joint eye (no Zenoh)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import toyplant as tp

from escher.schemas.messages import Prototype
from escher.services.fel.core import (
    DIVERGED_OUTPUT,
    CheckpointError,
    FelController,
    FelParams,
    JointInput,
    last_good,
)
from escher.services.fel.network import Network


def trial(mode: str, target, frames: int = 3600, **params):
    controller = FelController(FelParams(joint="vergence_right", **params), mode=mode)
    targets: list[float] = []
    errors = tp.run(controller, target, frames, targets=targets)
    return controller, errors, targets


def rms(errors: np.ndarray) -> float:
    return float(np.sqrt(np.nanmean(errors**2)))


def test_adaptive_acquires_jumps_much_faster_than_linear_and_network_dominates():
    _, e_lin, t_lin = trial("linear", tp.jumps(0))
    ctl, e_ada, t_ada = trial("adaptive", tp.jumps(0))
    lin = np.median(tp.acquisition_frames(e_lin, t_lin)[-20:])
    ada = np.median(tp.acquisition_frames(e_ada, t_ada)[-20:])
    assert lin >= 20  # the crude reflex alone is slow in the periphery
    assert ada <= lin / 4, (lin, ada)
    assert ctl.dominance > 0.5
    assert ctl.net.updates > 1000


def test_adaptive_pursuit_error_well_below_linear():
    _, e_lin, _ = trial("linear", tp.smooth(1))
    _, e_ada, _ = trial("adaptive", tp.smooth(1))
    assert rms(e_ada[-900:]) < 0.4 * rms(e_lin[-900:])


def test_crediting_the_wrong_frame_is_worse():
    """u_fb(k) must train the output of frame k - delay; crediting frame k itself fails."""
    _, aligned, _ = trial("adaptive", tp.smooth(1), delay_frames=2)
    _, misaligned, _ = trial("adaptive", tp.smooth(1), delay_frames=0)
    assert rms(aligned[-900:]) < 0.5 * rms(misaligned[-900:])


def test_same_seed_same_controller():
    a = trial("adaptive", tp.jumps(2), frames=600, seed=5)[1]
    b = trial("adaptive", tp.jumps(2), frames=600, seed=5)[1]
    c = trial("adaptive", tp.jumps(2), frames=600, seed=6)[1]
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)


def net(seed: int = 0) -> Network:
    return Network(np.ones(3), 1.0, 4, np.random.default_rng(seed))


def test_learning_moves_the_output_towards_the_error():
    n = net()
    x = np.array([0.3, -0.2, 0.5])
    before, cache = n.forward(x)
    n.learn(cache, 0.5, rate=0.1, momentum=0.0, decay=0.0)
    after, _ = n.forward(x)
    assert after > before


def test_momentum_accumulates_repeated_steps():
    x = np.array([0.3, -0.2, 0.5])
    a, b = net(), net()
    _, cache = a.forward(x)
    a.learn(cache, 0.1, rate=0.05, momentum=0.0, decay=0.0)
    first = a.w2 - b.w2
    w_before = a.w2.copy()
    a.learn(cache, 0.1, rate=0.05, momentum=0.0, decay=0.0)
    c = net()
    c.learn(cache, 0.1, rate=0.05, momentum=0.9, decay=0.0)
    c.learn(cache, 0.1, rate=0.05, momentum=0.9, decay=0.0)
    # Without momentum two steps are equal; with it the second is 1.9 times the first.
    np.testing.assert_allclose(a.w2 - w_before, first, rtol=1e-9)
    np.testing.assert_allclose(c.w2 - b.w2, first * (1 + 1.9), rtol=1e-9)


def test_weight_decay_shrinks_weights_without_error():
    n = net()
    norm = n.weight_norm()
    _, cache = n.forward(np.zeros(3))
    for _ in range(50):
        n.learn(cache, 0.0, rate=0.1, momentum=0.9, decay=0.01)
    # Decoupled from the learning rate and the momentum: exactly 1 % a step.
    assert n.weight_norm() == pytest.approx(norm * (1 - 0.01) ** 50, rel=1e-6)


def test_default_weight_decay_matters_over_one_run():
    # One minute of learning (1800 frames) on the toy eye, with and without the default
    # decay: the decay must change the learned weights measurably, not by a rounding.
    norms = {}
    for decay in (0.0, FelParams(joint="vergence_right").weight_decay):
        ctl = FelController(FelParams(joint="vergence_right", weight_decay=decay, seed=4))
        tp.run(ctl, tp.jumps(4), 1800)
        norms[decay] = ctl.net.weight_norm()
    without, with_decay = norms.values()
    assert with_decay < 0.9 * without


def inp(frame: int, e: float = 100.0, seen: bool = True) -> JointInput:
    return JointInput(frame=frame, t=frame / 30, seen=seen, error=(e, 0.0), q=0.1)


def test_modes():
    c = FelController(FelParams(joint="pan"), mode="linear")
    s = c.step(inp(0))
    assert s.kind == "position" and s.u_nn == 0.0 and s.u_fb == pytest.approx(-3e-4 * 100)
    assert s.value == pytest.approx(0.1 + s.u_fb)
    c.set_mode("fixed")
    for k in range(1, 5):
        s = c.step(inp(k))
    assert s.u_nn != 0.0 and c.net.updates == 0
    c.set_mode("adaptive")
    for k in range(5, 10):
        c.step(inp(k))
    assert c.net.updates > 0
    c.set_mode("held")
    assert c.step(inp(10)).kind == "hold"
    assert c.step(inp(11, seen=False)).kind == "hold"
    with pytest.raises(ValueError, match="unknown mode"):
        c.set_mode("turbo")
    with pytest.raises(ValueError):
        c.update_params({"gain": -1.0})
    with pytest.raises(ValueError, match="cannot change"):
        c.update_params({"hidden": 3})
    assert c.params.gain == 3e-4
    c.update_params({"gain": 1e-4})
    assert c.params.gain == 1e-4


def test_velocity_control_uses_flow():
    c = FelController(FelParams(joint="tilt", control="velocity"), mode="linear")
    s = c.step(JointInput(frame=0, t=0.0, seen=True, error=(0.0, 10.0), flow=(0.0, 200.0), horizontal=False))
    assert s.kind == "velocity"
    assert s.u_fb == pytest.approx(-(3e-4 * 200 + 4.5e-3 * 10))


def test_checkpoint_round_trip(tmp_path):
    a = FelController(FelParams(joint="vergence_left"), mode="adaptive")
    tp.run(a, tp.smooth(3), 300)
    path = tmp_path / "fel.npz"
    a.save(path)
    assert [p.name for p in tmp_path.iterdir()] == ["fel.npz"]  # no temporary left behind
    b = FelController(FelParams(joint="vergence_left", seed=9), mode="linear")
    b.restore(path)
    assert b.mode == "adaptive" and b.net.updates == a.net.updates
    x = np.array([50.0, 3.0, 10.0, 0.0, 0.1, 0.0, 0.01, 0.0])
    assert a.net.forward(x)[0] == b.net.forward(x)[0]
    with pytest.raises(ValueError, match="checkpoint is for"):
        FelController(FelParams(joint="pan")).restore(path)


def test_prototype_playback_then_resume():
    c = FelController(FelParams(joint="pan"), mode="adaptive")
    c.play(Prototype(t=0, frame=10, joint="pan", class_id=1, kind="velocity", values=[0.5, -0.5],
                     frames_per_sample=2))
    kinds = [c.step(inp(k)) for k in range(8, 16)]
    assert [s.kind for s in kinds[:2]] == ["position"] * 2  # adaptive until the prototype's frame
    assert [s.u_nn for s in kinds[2:6]] == [0.5, 0.5, -0.5, -0.5]  # the prototype, in the network's place
    assert all(s.value == pytest.approx(s.u_nn + s.u_fb) for s in kinds[2:6])  # plus the reflex
    assert all(not s.learned for s in kinds[2:6])
    assert c.mode == "adaptive"
    with pytest.raises(ValueError, match="prototype for"):
        c.play(Prototype(t=0, frame=0, joint="tilt", class_id=1, values=[0.0]))


def test_schedule_switches_mode_at_a_frame():
    c = FelController(FelParams(joint="pan"), mode="held")
    c.schedule([(3, "adaptive")])
    kinds = [c.step(inp(k)).kind for k in range(5)]
    assert kinds == ["hold", "hold", "hold", "position", "position"]
    assert c.mode == "adaptive"
    with pytest.raises(ValueError):
        c.schedule([(1, "sideways")])


def test_unseen_target_holds_then_drifts_back_to_rest():
    c = FelController(FelParams(joint="pan", recentre_after_frames=3, recentre_rate=0.5), mode="adaptive")
    steps = [c.step(JointInput(frame=k, t=k / 30, seen=False, q=0.4)) for k in range(6)]
    assert [s.kind for s in steps[:3]] == ["hold"] * 3  # three frames unseen: hold
    assert steps[3].kind == "position" and steps[3].value == pytest.approx(0.2)
    assert c.step(JointInput(frame=6, t=0.2, seen=True, error=(5.0, 0.0), q=0.2)).kind == "position"
    held = FelController(FelParams(joint="pan", recentre_after_frames=1), mode="held")
    assert all(held.step(JointInput(frame=k, t=0, seen=False, q=0.4)).kind == "hold" for k in range(5))


# ---- checkpoints that cannot be trusted, and divergence ---------------------------------
def _trained(frames: int = 300, **params) -> FelController:
    c = FelController(FelParams(joint="vergence_left", **params), mode="adaptive")
    tp.run(c, tp.smooth(3), frames)
    return c


def test_a_corrupt_checkpoint_is_set_aside_and_its_last_good_copy_restored(tmp_path):
    a = _trained()
    path = tmp_path / "fel.npz"
    a.save(path)
    good_updates = a.net.updates
    tp.run(a, tp.smooth(4), 60)
    a.save(path)  # the first save becomes the last good copy
    assert last_good(path).is_file() and a.net.updates > good_updates
    path.write_bytes(path.read_bytes()[:200])  # truncated, as by a full disk
    b = FelController(FelParams(joint="vergence_left"), mode="linear")
    problems = b.restore(path)
    assert b.net.updates == good_updates and b.mode == "adaptive"
    assert str(path) in problems[0] and "unusable" in problems[0]
    assert (tmp_path / "fel.npz.corrupt").is_file() and not path.exists()
    b.save(path)  # the next save does not rotate the corrupt file over the good copy
    assert FelController(FelParams(joint="vergence_left")).restore(path) == []
    path.unlink()  # deleting the checkpoint still means: start afresh
    fresh = FelController(FelParams(joint="vergence_left"))
    assert fresh.restore(path) == [] and fresh.net.updates == 0


def test_a_checkpoint_that_is_not_even_a_file_of_weights_starts_afresh(tmp_path):
    path = tmp_path / "fel.npz"
    path.write_bytes(b"not a checkpoint")
    c = FelController(FelParams(joint="vergence_left"))
    problems = c.restore(path)
    assert c.net.updates == 0 and len(problems) == 2 and "initial weights" in problems[-1]


def test_non_finite_weights_are_never_saved_and_refused_on_load(tmp_path):
    a = _trained()
    path = tmp_path / "fel.npz"
    a.save(path)
    before = path.read_bytes()
    a.net.w2 = a.net.w2.copy()
    a.net.w2[3] = np.nan
    with pytest.raises(CheckpointError, match="not finite"):
        a.save(path)
    assert path.read_bytes() == before  # the file on disk stays as it was
    # A NaN checkpoint written by something else is set aside on load.
    with np.load(path) as data:
        arrays = {k: data[k] for k in data.files}
    arrays["W1"] = arrays["W1"].copy()
    arrays["W1"][0, 0] = np.inf
    with path.open("wb") as f:
        np.savez(f, **arrays)
    c = FelController(FelParams(joint="vergence_left"))
    problems = c.restore(path)
    assert c.net.updates == 0 and "not finite" in problems[0]
    assert np.isfinite(c.net.weight_norm())


def test_settings_whose_learning_step_diverges_are_refused():
    # The settings, each within its own bound: together they blew the weights up.
    with pytest.raises(ValueError, match="diverges"):
        FelParams(joint="pan", learning_rate=10, momentum=0.999, gain=1)
    c = FelController(FelParams(joint="pan"))
    with pytest.raises(ValueError, match="diverges"):
        c.update_params({"learning_rate": 0.5})
    assert c.params.learning_rate == 0.02
    c.update_params({"learning_rate": 0.04})  # twice the default: still converges
    with pytest.raises(ValueError):
        c.update_params({"learning_rate": "0.03"})  # strict: a string is not a number


def test_a_diverging_network_falls_back_to_good_weights_and_counts_it():
    # Settings past the bound (constructed without validation) blow the network up on the
    # toy eye; every command stays finite and bounded, and each blow-up is counted.
    params = FelParams.model_construct(**{**FelParams(joint="vergence_right").model_dump(),
                                          "learning_rate": 10.0, "momentum": 0.999, "gain": 1.0})
    c = FelController(params, mode="adaptive")
    nets: list[float] = []
    original = c.step

    def step(x):
        s = original(x)
        nets.append(s.u_nn)
        return s

    c.step = step
    tp.run(c, tp.jumps(0), 600)
    assert c.divergences >= 1 and c.config()["divergences"] == c.divergences
    assert all(abs(u) <= DIVERGED_OUTPUT * c.net.out_scale for u in nets)
    assert np.isfinite(c.net.weight_norm())


def test_the_default_settings_never_diverge():
    c = _trained(1800)
    assert c.divergences == 0


def _hold_on_a_still_light(playback_reflex: bool) -> tuple[np.ndarray, list, FelController]:
    """Fixate a still light, then play a hold that drifts at 10 mrad/s for 10 s."""
    c = FelController(FelParams(joint="vergence_right", playback_reflex=playback_reflex), mode="linear")
    eye = tp.ToyEye()
    light = math.radians(5.0)
    tp.run(c, lambda t: light, 150, eye=eye)  # the reflex alone fixates it
    c.set_mode("adaptive")
    start = 150
    c.play(Prototype(t=0, frame=start, joint="vergence_right", class_id=3, kind="velocity",
                     values=[0.01] * 300, yield_px=20.0))
    errors, steps = np.full(300, np.nan), []
    for k in range(start, start + 300):
        e = eye.pixel_error(light)
        errors[k - start] = e
        step = c.step(JointInput(frame=k, t=eye.t, seen=True, error=(e, 0.0), q=eye.q, qdot=eye.qdot))
        steps.append(step)
        eye.submit(step.kind, step.value)
        eye.advance()
    return errors, steps, c


def test_a_drifting_hold_yields_to_learning_without_the_reflex_under_it():
    errors, steps, _ = _hold_on_a_still_light(playback_reflex=False)
    played = [s.u_fb == 0.0 and s.kind == "velocity" for s in steps]
    yielded = played.index(False)  # the hold gave way once the drift took the light 20 px off
    assert 5 < yielded < 150 and np.abs(errors[yielded - 3:yielded + 1]).max() > 20.0
    assert any(s.learned for s in steps[yielded:])  # and the joint learns again


def test_the_reflex_under_a_hold_keeps_the_light_fixated_and_learning_gated():
    errors, steps, c = _hold_on_a_still_light(playback_reflex=True)
    assert all(s.kind == "velocity" and not s.learned for s in steps)  # the whole hold played
    assert np.abs(errors[30:]).max() < 3.0, np.abs(errors).max()  # the reflex takes out the drift
    assert all(s.u_nn == 0.01 for s in steps)  # the prototype's part is reported as u_nn
    assert any(s.u_fb != 0.0 for s in steps)
    # An unseen target gives the reflex nothing to say: the prototype alone plays.
    c.play(Prototype(t=0, frame=500, joint="vergence_right", class_id=3, kind="velocity", values=[0.02] * 3))
    step = c.step(JointInput(frame=500, t=500 / 30, seen=False, q=0.0))
    assert (step.kind, step.value, step.u_fb) == ("velocity", 0.02, 0.0)


def test_the_finiteness_check_finds_one_bad_value_and_passes_huge_finite_ones():
    from escher.services.fel.core import _finite

    good = {"W1": np.ones((3, 4)), "b2": np.array(0.5), "updates": np.array(7)}
    assert _finite(good)
    for bad in (np.nan, np.inf, -np.inf):
        w = np.ones((3, 4))
        w[2, 1] = bad
        assert not _finite({**good, "W1": w})
    # Finite values whose sum overflows are finite: the slow look decides.
    assert _finite({**good, "W1": np.full((3, 4), 1e308)})
    assert not _finite({"a": np.array([1e308, 1e308]), "b": np.array([np.nan])})
