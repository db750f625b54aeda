"""The long-term stability experiment: its phases are a file, each phase resumes the one
before, the two arms differ only by the memory, and the score compares (c) with the end
of (a), the same gestures."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from escher.services.experiment.stability import PHASES_FILE, phases, score_arm, stability_plan


def test_the_phases_file_makes_three_chained_runs_per_arm_the_same_but_for_the_memory():
    assert [p.name for p in phases(PHASES_FILE)] == ["a", "a_end", "b", "c"]
    plan = stability_plan(4)
    memory, none = plan["memory"], plan["none"]
    for arm in (memory, none):
        assert [m.run.resume_from for m in arm] == [None, *[m.name for m in arm[:-1]]]
    for with_, without in zip(memory, none, strict=True):
        assert with_.run.scenario == without.run.scenario and with_.run.joints == without.run.joints
        assert without.memory is None
    assert [m.memory for m in memory] == ["learn", "learn", "full", "full"]  # it learns the repertoire in (a)
    assert [m.resume_memory_from for m in memory] == [None, *[m.name for m in memory[:-1]]]
    a, a_end, b, c = (m.run.scenario for m in memory)
    assert a.stimulus.kind == c.stimulus.kind == "gestures" and b.stimulus.kind != "gestures"
    assert a.stimulus == c.stimulus and a.seed != c.seed  # the repertoire again, a new draw...
    assert a_end == c.model_copy(update={"name": a_end.name})  # ...the same gestures as the end of (a)
    assert stability_plan(4, quick=True)["none"][0].run.duration_s < none[0].run.duration_s


def _data(errors: list[float]) -> SimpleNamespace:
    """A recording of gestures of 30 frames each (blank 10 between), each tracked with a
    constant error."""
    label, err = [], []
    for e in errors:
        label += ["horizontal"] * 30 + [None] * 10
        err += [e] * 30 + [np.nan] * 10
    n = len(label)
    error = np.stack([np.array(err), np.zeros(n)], axis=1)
    seen = ~np.isnan(np.array(err))
    return SimpleNamespace(frames=n, label=label, period=1 / 30, error={"left": error, "right": error},
                           seen={"left": seen, "right": seen})


def test_the_score_is_the_error_in_c_over_the_end_of_a():
    a = _data([10.0, 10.0, 10.0])
    c = _data([20.0, 10.0, 10.0])
    r = score_arm(a, c)
    assert r["gestures_a_end"] == 3 and r["gestures_c"] == 3
    assert r["rms_end_of_a"] == pytest.approx(10.0)
    assert r["c_over_end_of_a"] == pytest.approx(np.sqrt((400 + 100 + 100) / 3) / 10)
    assert r["first_third_of_c_over_end_of_a"] == pytest.approx(2.0)
    assert r["curve_c"] == pytest.approx([20.0, 10.0, 10.0])


def test_the_table_and_the_curve_show_each_seed_and_arm(tmp_path):
    from escher.services.experiment.stability import figure, markdown

    r = score_arm(_data([10.0, 10.0, 10.0]), _data([20.0, 10.0, 10.0]))
    held = {**r, "b_playback_share": 0.9, "b_learning_share": 0.1}
    results = {"0": {"memory": held, "none": r}, "1": {"memory": held, "none": r}}
    text = markdown(results, quick=True)
    assert text.count("| 1.41 |") == 4 and "quick: indicative" in text
    assert text.count("| 90% | 10% |") == 2 and text.count("| — | — |") == 2  # how (b) was spent
    assert (tmp_path / figure(results, tmp_path / "c.png")).stat().st_size > 5000
