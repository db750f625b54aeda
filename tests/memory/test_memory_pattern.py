"""Segmentation by blank periods, and gesture -> fixed-length pattern (§4.2)."""

from __future__ import annotations

import numpy as np
import pytest
from memory_synth import stream

from escher.services.memory.pattern import (
    FrameSample,
    Gesture,
    PatternSpec,
    Segmenter,
    build_pattern,
    displacement,
    normalise,
    resample,
)


def test_segmenter_finds_the_known_gesture_boundaries():
    frames, truth = stream(12, seed=3)
    seg = Segmenter(min_blank=4, min_frames=10)
    found = [g for g in (seg.add(f) for f in frames) if g is not None]
    assert [(g.start, g.end) for g in found] == [(a, b) for a, b, _ in truth]
    assert [g.index for g in found] == list(range(12))


def test_short_dropouts_stay_inside_a_gesture_and_blips_are_ignored():
    def sample(k: int, seen: bool) -> FrameSample:
        return FrameSample(k, k / 30, seen, {"tilt": 0.0}, {"tilt": "position"}, (0.0,) * 4)

    seen = [False] * 5 + [True] * 20 + [False] * 2 + [True] * 20 + [False] * 6 + [True] * 3 + [False] * 8
    seg = Segmenter(min_blank=4, min_frames=10)
    found = [g for g in (seg.add(sample(k, s)) for k, s in enumerate(seen)) if g is not None]
    assert [(g.start, g.end) for g in found] == [(5, 46)]  # the 2-frame dropout is inside; the blip is not a gesture
    assert seg.discarded == 1


def test_displacement_of_position_and_velocity_commands():
    dt = np.full(3, 0.1)
    np.testing.assert_allclose(
        displacement(np.array([1.0, 1.2, 0.0, 1.5]), ["position", "position", "hold", "position"], dt),
        [0.0, 0.2, 0.2, 0.5])
    np.testing.assert_allclose(
        displacement(np.array([1.0, 2.0, 9.0, 1.0]), ["velocity", "velocity", "hold", "velocity"], dt),
        [0.0, 0.1, 0.3, 0.3])


def test_resample_keeps_the_ends_and_gives_n_points():
    seq = np.sin(np.linspace(0, 2 * np.pi, 73))
    out = resample(seq, 10)
    assert out.shape == (1, 10)
    assert out[0, 0] == pytest.approx(0.0) and out[0, -1] == pytest.approx(0.0, abs=1e-12)
    np.testing.assert_allclose(out[0], np.sin(np.linspace(0, 2 * np.pi, 10)), atol=2e-3)


def test_group_normalisation_keeps_relative_amplitudes_sequence_normalisation_does_not():
    group = np.vstack([2.0 * np.sin(np.linspace(0, 6, 10)), 0.01 * np.cos(np.linspace(0, 6, 10))])
    by_group, scale = normalise(group, "group", 1e-3)
    assert np.abs(by_group).max() == pytest.approx(1.0)
    assert np.abs(by_group[1]).max() < 0.01
    by_seq, _ = normalise(group, "sequence", 1e-3)
    assert np.abs(by_seq[1]).max() == pytest.approx(1.0)  # the still joint's noise blown up


def test_pattern_is_fixed_length_and_removes_amplitude_and_duration():
    frames, truth = stream(40, seed=1, kinds=("horizontal",), noise=0.0)
    seg = Segmenter()
    gestures = [g for g in (seg.add(f) for f in frames) if g is not None]
    spec = PatternSpec()
    patterns = [build_pattern(g, spec) for g in gestures]
    assert {p.vector.shape for p in patterns} == {(80,)}
    assert len({g.frames for g in gestures}) > 5  # durations differ…
    assert np.ptp([p.motor_scale for p in patterns]) > 0.05  # …and amplitudes do
    motor = np.array([p.vector[:40] for p in patterns])
    assert np.abs(motor - motor.mean(axis=0)).max() < 0.05  # …yet the motor parts agree
    assert all(np.abs(p.vector[:40]).max() == pytest.approx(1.0) for p in patterns)
    first = patterns[0]
    assert first.frames == gestures[0].frames and first.motor.shape == (4, spec.detail)
    strided = build_pattern(gestures[0], PatternSpec(stride=3))
    assert np.abs(strided.vector - first.vector).max() < 0.1  # every third frame is enough


def test_contaminated_gesture_is_flagged():
    s = FrameSample(0, 0.0, True, {}, {}, (0.0,) * 4, playback=True)
    assert Gesture([s]).contaminated


def test_a_stretch_that_never_blanks_is_cut_into_episodes_each_announced_the_frame_before():
    def sample(k: int, seen: bool) -> FrameSample:
        return FrameSample(k, k / 30, seen, {"tilt": 0.0}, {"tilt": "position"}, (0.0,) * 4)

    # a stretch of 170 frames (a 2-frame dropout in it), a blank, a stretch of 120
    seen = [False] * 5 + [True] * 140 + [False] * 2 + [True] * 28 + [False] * 6 + [True] * 120 + [False] * 6
    seg = Segmenter(min_blank=4, min_frames=10, window=100, episode=30)
    found, announced = [], []
    for k, s in enumerate(seen):
        announced.append(seg.closes_next())
        g = seg.add(sample(k, s))
        if g is not None:
            found.append(g)
    # the first episode after `window` frames, the next every `episode` while the stretch goes on
    # (a dropout does not end it, and counts in its length), and after a blank, `window` again
    assert [(g.start, g.end, g.part) for g in found] == [
        (5, 104, "onset"), (105, 134, "episode"), (135, 164, "episode"), (165, 174, "end"),
        (181, 280, "onset"), (281, 300, "end")]
    assert [g.cut for g in found] == [True, True, True, False, True, False]
    # the frame that ends each (its last, or its blank's fourth) was announced, and only those
    assert [k for k, a in enumerate(announced) if a] == [104, 134, 164, 174 + 4, 280, 300 + 4]


def test_displacement_of_a_joint_that_switches_between_position_and_velocity():
    dt = np.full(5, 0.1)
    # angles, then rates (a prototype took the joint), then angles again
    np.testing.assert_allclose(
        displacement(np.array([1.0, 1.1, 2.0, -1.0, 0.0, 1.3]),
                     ["position", "position", "velocity", "velocity", "velocity", "position"], dt),
        [0.0, 0.1, 0.1, 0.3, 0.2, 0.3])
    # the same numbers as before for sequences of one kind
    kinds = ["hold", "velocity", "hold", "velocity"]
    np.testing.assert_allclose(displacement(np.array([0.0, 2.0, 9.0, 1.0]), kinds, dt[:3]), [0.0, 0.0, 0.2, 0.2])
