"""Stimulus scripts: seeded, loadable from files, with the promised geometry."""

import json
import math

import numpy as np
import pytest
import yaml

from escher.services.plant.head import Head
from escher.services.plant.stimuli import (
    Gestures,
    PendulumParams,
    PeripheralFlashes,
    Scenario,
    SmoothLight,
    make_stimulus,
)


def positions(stim, times, **kw):
    return [tuple(t.position) for ts in (stim.targets(t, **kw) for t in times) for t in ts]


def test_smooth_light_seeded_and_smooth():
    sc = Scenario(seed=4, stimulus=SmoothLight(amplitude_deg=15))
    times = np.arange(0, 10, 1 / 30)
    a = positions(make_stimulus(sc), times)
    assert a == positions(make_stimulus(sc), times)
    assert a != positions(make_stimulus(sc.model_copy(update={"seed": 5})), times)
    p = np.array(a)
    steps = np.linalg.norm(np.diff(p, axis=0), axis=1)
    assert steps.max() < 0.1  # smooth at 30 Hz
    dist = np.linalg.norm(p - np.array([0, 0, 0.13]), axis=1)
    assert dist.min() >= 1.0 - 1e-9 and dist.max() <= 2.0 + 1e-9
    az = np.degrees(np.arctan2(p[:, 1], p[:, 0]))
    assert np.abs(az).max() <= 15.0 + 1e-6 and np.ptp(az) > 5.0


def test_peripheral_flashes_at_least_20_deg_from_gaze():
    sc = Scenario(seed=2, duration_s=20, stimulus=PeripheralFlashes())
    stim = make_stimulus(sc)
    assert len(stim.onsets) >= 5
    origin = np.array([0.0, 0.0, 0.13])
    rng = np.random.default_rng(0)
    for i, on in enumerate(stim.onsets):
        g = rng.normal(size=3) * 0.2 + np.array([1.0, 0, 0])
        g /= np.linalg.norm(g)
        (target,) = stim.targets(on + 1e-6, gaze=(origin, g))
        d = np.asarray(target.position) - origin
        off = math.degrees(math.acos(d @ g / np.linalg.norm(d)))
        assert 20.0 - 1e-6 <= off <= 40.0 + 1e-6
        assert stim.label(on + 0.5) == f"flash_{i}"
        # stays where it appeared, whatever the gaze does later
        (later,) = stim.targets(on + 0.9, gaze=(origin, np.array([0.0, 1.0, 0.0])))
        assert later.position == target.position
        assert stim.targets(on + sc.stimulus.duration_s + 1e-6) == []


def test_pendulum_swings_with_real_dynamics():
    with Head() as head:
        stim = make_stimulus(Scenario(stimulus=PendulumParams(length_m=0.6, amplitude_deg=20)), head.client)
        ys = []
        for f in range(0, 120):
            head.step_to_frame(f)
            (t,) = stim.targets(head.time)
            ys.append(t.position[1])
            pivot = np.array(stim.p.pivot)
            assert np.linalg.norm(np.asarray(t.position) - pivot) == pytest.approx(0.6, abs=1e-3)
    ys = np.array(ys)
    crossings = np.where(np.diff(np.sign(ys)) != 0)[0]
    period = 2 * np.mean(np.diff(crossings)) / 30
    assert period == pytest.approx(2 * math.pi * math.sqrt(0.6 / 9.81), rel=0.05)
    assert ys.max() == pytest.approx(0.6 * math.sin(math.radians(20)), rel=0.05)


def test_pendulum_needs_client():
    with pytest.raises(ValueError, match="client"):
        make_stimulus(Scenario(stimulus=PendulumParams()))


def test_gestures_blank_and_labelled():
    sc = Scenario(seed=1, duration_s=40, stimulus=Gestures())
    stim = make_stimulus(sc)
    assert len(stim.segments) >= 6
    kinds = {s[2] for s in stim.segments}
    assert len(kinds) >= 3
    first = stim.segments[0]
    assert stim.targets(first[0] - 1e-3) == [] and stim.label(first[0] - 1e-3) is None
    for start, end, kind, amp, _ in stim.segments:
        mid = stim.targets(0.5 * (start + end))
        assert len(mid) == 1 and mid[0].label == kind == stim.label(0.5 * (start + end))
        assert stim.targets(end + 1e-4) == []  # blank after
        path = np.array([stim.targets(t)[0].position for t in np.linspace(start, end, 50, endpoint=False)])
        spread = np.ptp(path, axis=0)
        axis = {"horizontal": 1, "vertical": 2, "depth": 0, "circular": 1}[kind]
        assert spread[axis] > 0.5 * amp
        if kind in ("horizontal", "vertical", "depth"):
            assert np.delete(spread, axis).max() < 1e-9


def test_scenario_files(tmp_path):
    sc = Scenario(name="flash", seed=9, duration_s=12, stimulus=PeripheralFlashes(duration_s=0.8))
    (tmp_path / "s.json").write_text(sc.model_dump_json())
    (tmp_path / "s.yaml").write_text(yaml.safe_dump(json.loads(sc.model_dump_json())))
    assert Scenario.from_file(tmp_path / "s.json") == sc
    assert Scenario.from_file(tmp_path / "s.yaml") == sc
    (tmp_path / "bad.yaml").write_text("stimulus: {kind: fireworks}\n")
    with pytest.raises(ValueError):
        Scenario.from_file(tmp_path / "bad.yaml")
