"""The run-time Kohonen map: it learns, it is seeded, it stays plastic, it recognises."""

from __future__ import annotations

import numpy as np
import pytest
from memory_synth import stream

from escher.services.memory.pattern import PatternSpec, Segmenter, build_pattern
from escher.services.memory.som import SensorimotorMap, SomParams, cut, schedule


def patterns(n: int, seed: int) -> tuple[np.ndarray, list[str]]:
    frames, truth = stream(n, seed=seed)
    seg = Segmenter()
    gestures = [g for g in (seg.add(f) for f in frames) if g is not None]
    return np.array([build_pattern(g, PatternSpec()).vector for g in gestures]), [k for *_, k in truth]


def adjusted_rand(a: list, b: list) -> float:
    from math import comb

    a_ids, b_ids = {x: i for i, x in enumerate(dict.fromkeys(a))}, {x: i for i, x in enumerate(dict.fromkeys(b))}
    table = np.zeros((len(a_ids), len(b_ids)), int)
    for x, y in zip(a, b, strict=True):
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
    majority = {c: max(set(labels), key=[lab for lab, f in zip(labels, found, strict=True) if f == c].count)
                for c in m.classes}
    test, truth = patterns(40, seed=6)
    ids = [m.identify(x) for x in test]
    accuracy = np.mean([i.class_id is not None and majority[i.class_id] == t for i, t in zip(ids, truth, strict=True)])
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
    circ = [x for x, k in zip(*patterns(20, seed=10), strict=True) if k == "circular"]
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
    circ = np.array([x for x, k in zip(*patterns(40, seed=13), strict=True) if k == "circular"])
    before = m.quantisation_error(circ)
    for x in circ[: len(circ) // 2]:
        m.learn(x)
    assert m.quantisation_error(circ[len(circ) // 2:]) < 0.6 * before
    assert len(m.classes) == 4


def test_the_cut_picks_the_best_separated_partition_and_one_class_without_structure():
    rng = np.random.default_rng(5)
    centres = np.array([[0.0, 0.0], [6.0, 0.0], [0.0, 6.0]])
    pts = np.vstack([c + rng.normal(0, 0.5, (8, 2)) for c in centres])
    owner = np.arange(len(pts))  # each point its own unit, winning one pattern: itself
    labels = cut(pts, pts, owner, max_classes=8, min_size=3, structure=0.5)
    assert len(set(labels)) == 3 and all(len(set(labels[i:i + 8])) == 1 for i in (0, 8, 16))
    blob = rng.normal(0, 1, (30, 2))  # one cloud: no cut is well separated
    assert set(cut(blob, blob, np.arange(30), 8, 3, 0.5)) == {0}
    # Two real groups and two strays: the strays (fewer than min_size) are no class of their own.
    two = np.vstack([rng.normal(0, 0.3, (10, 2)), rng.normal(0, 0.3, (10, 2)) + 8, [[4, 20], [20, 4]]])
    assert len(set(cut(two, two, np.arange(22), 8, 3, 0.5))) == 2


@pytest.mark.system  # long learning runs
@pytest.mark.parametrize("kinds", [1, 2, 3, 4, 5, 6])
def test_the_classes_found_are_the_hidden_kinds_for_one_to_six_kinds(kinds):
    """Streams of 1 to 6 hidden kinds (chosen at random from six), seeds no other test
    uses: the map's classes are the kinds (one kind: one class, not two halves of it)."""
    from memory_synth import KINDS, MORE_KINDS

    for seed in (301, 302):
        rng = np.random.default_rng(seed * 10 + kinds)
        chosen = tuple(str(k) for k in rng.choice(KINDS + MORE_KINDS, kinds, replace=False))
        frames, truth = stream(30 * kinds, seed=seed, kinds=chosen)
        seg = Segmenter()
        x = np.array([build_pattern(g, PatternSpec()).vector for g in (seg.add(f) for f in frames) if g is not None])
        m = SensorimotorMap(x.shape[1], SomParams(seed=seed))
        for v in x:
            m.learn(v)
        found = m.pattern_classes().tolist()
        assert len(m.classes) == kinds, (chosen, seed)
        if kinds > 1:
            assert adjusted_rand(found, [k for *_, k in truth]) >= 0.9, (chosen, seed)


def test_a_full_run_map_that_separates_four_kinds_gets_four_classes():
    """The map and patterns of a full-length training run (data/full_run_map.npz: 140
    gestures, four kinds, each in its own region of the U-matrix) on which the earlier cut,
    at the largest jump in merge height, found a single class (adjusted Rand index 0)."""
    from pathlib import Path

    data = np.load(Path(__file__).parent / "data" / "full_run_map.npz")
    m = SensorimotorMap(data["patterns"].shape[1], SomParams())
    m.som.get_weights()[...] = data["weights"]
    m.patterns = data["patterns"].astype(float)
    m.extract_classes()
    found, labels = m.pattern_classes().tolist(), data["labels"].tolist()
    assert len(m.classes) == 4
    assert adjusted_rand(found, labels) >= 0.9
