"""The run-time Kohonen map: it learns, it is seeded, it stays plastic, it recognises."""

from __future__ import annotations

import numpy as np
import pytest

from escher.services.memory.pattern import PatternSpec, Segmenter, build_pattern
from escher.services.memory.som import SensorimotorMap, SomParams, average_linkage, cut, schedule

from memory_synth import stream


def patterns(n: int, seed: int) -> tuple[np.ndarray, list[str]]:
    frames, truth = stream(n, seed=seed)
    seg = Segmenter()
    gestures = [g for g in (seg.add(f) for f in frames) if g is not None]
    return np.array([build_pattern(g, PatternSpec()).vector for g in gestures]), [k for *_, k in truth]


def adjusted_rand(a: list, b: list) -> float:
    from math import comb

    a_ids, b_ids = {x: i for i, x in enumerate(dict.fromkeys(a))}, {x: i for i, x in enumerate(dict.fromkeys(b))}
    table = np.zeros((len(a_ids), len(b_ids)), int)
    for x, y in zip(a, b):
        table[a_ids[x], b_ids[y]] += 1
    index = sum(comb(int(v), 2) for v in table.ravel())
    ra, rb = sum(comb(int(v), 2) for v in table.sum(1)), sum(comb(int(v), 2) for v in table.sum(0))
    expected = ra * rb / comb(len(a), 2)
    return (index - expected) / ((ra + rb) / 2 - expected)


def test_schedule_decays_to_its_floor_not_to_zero():
    assert schedule(0, 0.5, 0.05, 20) == 0.5
    assert schedule(20, 0.5, 0.05, 20) == pytest.approx(0.05 + 0.45 / 2)
    assert schedule(10**7, 0.5, 0.05, 20) == pytest.approx(0.05, abs=1e-5)


def test_quantisation_error_falls_with_training():
    data, _ = patterns(60, seed=0)
    m = SensorimotorMap(data.shape[1], SomParams(seed=2))
    before = m.quantisation_error(data)
    for x in data[:20]:
        m.learn(x)
    middle = m.quantisation_error(data)
    for x in data[20:]:
        m.learn(x)
    after = m.quantisation_error(data)
    assert after < middle < before


def test_same_seed_same_map_other_seed_other_map():
    data, _ = patterns(20, seed=4)
    maps = []
    for seed in (7, 7, 8):
        m = SensorimotorMap(data.shape[1], SomParams(seed=seed))
        for x in data:
            m.learn(x)
        maps.append(m)
    np.testing.assert_array_equal(maps[0].weights, maps[1].weights)
    np.testing.assert_array_equal(maps[0].unit_class, maps[1].unit_class)
    assert not np.array_equal(maps[0].weights, maps[2].weights)


def test_four_synthetic_classes_emerge_and_held_out_gestures_are_recognised():
    train, labels = patterns(80, seed=5)
    m = SensorimotorMap(train.shape[1], SomParams(seed=0))
    for x in train:
        m.learn(x)
    found = m.pattern_classes()
    assert len(m.classes) == 4
    assert adjusted_rand(labels, list(found)) > 0.9
    majority = {c: max(set(labels), key=[l for l, f in zip(labels, found) if f == c].count) for c in m.classes}
    test, truth = patterns(40, seed=6)
    ids = [m.identify(x) for x in test]
    accuracy = np.mean([i.class_id is not None and majority[i.class_id] == t for i, t in zip(ids, truth)])
    assert accuracy >= 0.95
    assert np.mean([i.membership for i in ids]) > 0.9


def test_novel_patterns_have_a_larger_quantisation_error():
    frames, truth = stream(60, seed=9, kinds=("horizontal", "vertical", "depth"))
    seg = Segmenter()
    data = np.array([build_pattern(g, PatternSpec()).vector for g in (seg.add(f) for f in frames) if g is not None])
    m = SensorimotorMap(data.shape[1], SomParams(seed=0))
    for x in data:
        m.learn(x)
    novel, _ = patterns(20, seed=10)
    circ = [x for x, k in zip(*patterns(20, seed=10)) if k == "circular"]
    known = [m.identify(x).quantisation_error for x in data[-10:]]
    assert np.median([m.identify(x).quantisation_error for x in circ]) > 2 * np.median(known)
    assert any(m.identify(x).novel for x in circ)


def test_the_map_stays_plastic_for_a_class_that_comes_late():
    early, _ = patterns(60, seed=11)
    frames, _ = stream(40, seed=12, kinds=("horizontal", "vertical", "depth"))
    seg = Segmenter()
    first = np.array([build_pattern(g, PatternSpec()).vector for g in (seg.add(f) for f in frames) if g is not None])
    m = SensorimotorMap(first.shape[1], SomParams(seed=0))
    for x in first:
        m.learn(x)
    circ = np.array([x for x, k in zip(*patterns(40, seed=13)) if k == "circular"])
    before = m.quantisation_error(circ)
    for x in circ[: len(circ) // 2]:
        m.learn(x)
    assert m.quantisation_error(circ[len(circ) // 2:]) < 0.6 * before
    assert len(m.classes) == 4


def test_average_linkage_cut_at_the_largest_gap():
    pts = np.array([[0.0], [0.1], [0.2], [5.0], [5.1], [10.0], [10.2]])
    labels = cut(average_linkage(pts), len(pts), max_classes=5, min_gap=1.5, floor=1.0)
    assert len(set(labels)) == 3 and labels[0] == labels[2] != labels[3] == labels[4] != labels[5]
    one = cut(average_linkage(np.array([[0.0], [0.1], [0.2]])), 3, 5, min_gap=10.0)
    assert set(one) == {0}
