"""`escher bench --only realtime_heads`: several realtime heads on one router.

No speed is asserted (a benchmark is not a timed test): the quick run must report, per
head count, each head's rate, late share and answered share, a verdict consistent with
the stated criterion, and the count held; the criterion itself and ``--merge`` are
checked on synthetic data.
"""

from __future__ import annotations

import re

import pytest

from escher.benchmarks import loop, report, suite
from escher.schemas.messages import JOINTS, Clock, JointCommand

PERIOD = 1 / 30


def synthetic(frames: int, late: set[int], unanswered: set[int] = frozenset(), start: float = 1000.0) -> dict:
    """An observer's data for one head: frame k published on time, or 20 ms late (> half a period)."""
    clocks = [(0.0, Clock(t=k * PERIOD, frame=k, clock="realtime", period=PERIOD,
                          wall=start + k * PERIOD + (0.02 if k in late else 0.0))) for k in range(frames)]
    commands = [(0.0, JointCommand(t=k * PERIOD, frame=k, joint=j, kind="position"))
                for k in range(frames) if k not in unanswered for j in JOINTS]
    return {"clock": clocks, "command": commands}


def test_late_and_unanswered_frames_are_counted_in_the_common_window():
    data = synthetic(300, late=set(range(100, 110)), unanswered={5, 6})
    stats = loop._realtime_head_stats(data, 1000.0, 1000.0 + 299 * PERIOD, None)
    assert stats["frames_in_window"] == 300 and stats["late_frames"] == 10
    assert stats["late_share_pct"] == pytest.approx(100 * 10 / 300, abs=0.01)
    assert stats["answered_pct"] == pytest.approx(100 * 298 / 300, abs=0.01)
    assert stats["frame_rate_hz"] == pytest.approx(30.0, abs=0.01)
    assert stats["held"] is True and stats["missed"] == []
    # Only the window counts: the same late frames outside it do not.
    inside = loop._realtime_head_stats(data, 1000.0 + 150 * PERIOD, 1000.0 + 299 * PERIOD, None)
    assert inside["late_frames"] == 0 and inside["frames_in_window"] == 150


def test_a_head_that_falls_behind_misses_with_its_reasons():
    late = set(range(0, 300, 10))  # 10 % late
    stats = loop._realtime_head_stats(synthetic(300, late, unanswered=set(range(0, 300, 5))),
                                      1000.0, 1000.0 + 10.0, {"frames": 300, "late": 30})
    assert stats["held"] is False
    assert any("late" in m for m in stats["missed"]) and any("answered" in m for m in stats["missed"])
    assert stats["plant_late_share_pct"] == 10.0


def test_merge_replaces_only_the_benchmarks_run_again():
    machine = {**suite.machine(), "load_average_end": [0, 0, 0]}
    old = {"quick": False, "date": "2025-01-01T00:00:00+00:00", "machine": machine,
           "settings": {"codec": {"repeats": 30}}, "results": {"codec": {"x": 1}}, "errors": {"realtime_heads": "Boom"},
           "seconds": {"codec": 1.0, "realtime_heads": 2.0}, "total_seconds": 3.0}
    run = {"held": 2, "capped": False, "max_heads": 8, "duration_s": 30.0, "date": "2025-01-02T00:00:00+00:00",
           "criterion": {"late_pct_max": 5.0, "min_hz": 29.0, "answered_pct_min": 95.0},
           "load_average_start": [3.0, 2.0, 1.0], "load_average_end": [3.0, 2.0, 1.0], "runs": {}}
    new = {"quick": False, "date": "2025-01-02T00:00:00+00:00",
           "machine": {**suite.machine(), "load_average_start": [3.0, 2.0, 1.0], "load_average_end": [3.5, 2.0, 1.0]},
           "settings": {"realtime_heads": {"max_heads": 8, "duration": 30.0}}, "results": {"realtime_heads": run},
           "errors": {}, "seconds": {"realtime_heads": 100.0}}
    doc = suite.merge(old, new)
    assert doc["results"] == {"codec": {"x": 1}, "realtime_heads": run} and doc["errors"] == {}
    assert doc["date"] == old["date"] and doc["merged"]["realtime_heads"]["load_average_start"] == [3.0, 2.0, 1.0]
    assert doc["figures"]["realtime_heads"]["value"] == 2
    assert "realtime_heads` measured separately" in report.render(doc)
    with pytest.raises(ValueError):
        suite.merge({**old, "quick": True}, new)


def check_quick_realtime_heads(doc: dict, stdout: str, out) -> None:
    """The quick run's realtime_heads part (called by test_bench_quick, which runs the
    whole quick suite once: a second run of this benchmark alone would cost as much)."""
    rh = doc["results"]["realtime_heads"]
    assert rh["max_heads"] == suite.PLAN["realtime_heads"][0]["max_heads"]
    counts = [int(n) for n in rh["runs"]]
    assert counts == list(range(1, len(counts) + 1)) and 1 <= len(counts) <= rh["max_heads"]
    for n, run in rh["runs"].items():
        assert len(run["heads"]) == int(n) and len(set(run["heads"])) == int(n)
        assert run["common_window_s"] > 0 and len(run["load_average_start"]) == 3
        for name, head in run["heads"].items():
            assert head["frames_in_window"] >= 2, name
            assert 0 <= head["late_share_pct"] <= 100 and 0 <= head["answered_pct"] <= 100, name
            assert head["frame_rate_hz"] > 0 and head["plant"]["frames"] > 0, name
            ok = (head["late_share_pct"] <= rh["criterion"]["late_pct_max"]
                  and head["frame_rate_hz"] >= rh["criterion"]["min_hz"]
                  and head["answered_pct"] >= rh["criterion"]["answered_pct_min"])
            assert head["held"] is ok and (head["missed"] == []) is ok, (name, head)
        assert run["held"] is all(h["held"] for h in run["heads"].values())
    # The count held is the last count at which every head held; it stops at the first miss.
    verdicts = [rh["runs"][str(n)]["held"] for n in counts]
    assert all(verdicts[:-1]) and rh["held"] == (counts[-1] if verdicts[-1] else counts[-1] - 1)
    fig = doc["figures"]["realtime_heads"]
    assert fig["value"] == rh["held"] and fig["unit"] == "heads"
    m = re.search(r"^heads held in realtime: (\d+)", stdout, re.MULTILINE)
    assert m and int(m.group(1)) == rh["held"], stdout
    text = out.with_suffix(".md").read_text()
    assert "Several heads in realtime" in text and f"heads held in realtime: {rh['held']}" in text
