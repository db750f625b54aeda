"""The report's metrics on synthetic runs built to fool the metrics they replace.

Each test makes a run whose recording says one thing while a naive metric says another
(a vibration the eyes cancel read as coordination, a large but harmful network read as
dominant, a median hiding the worst seed, an untrained phase in the median, a flash never
acquired dropped from it) and checks that the report's metric is not fooled.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from escher.schemas.messages import EYES, JOINTS
from escher.services.experiment import report
from escher.services.experiment.score import (
    RunData,
    acquisitions,
    coordination,
    dominance_time,
    floor_frames,
    helps_from,
    period2_amplitude,
)

FPS = 30.0


def run_data(n: int) -> RunData:
    nan = lambda: np.full(n, np.nan)  # noqa: E731
    return RunData(
        frames=n, t=np.arange(n) / FPS, ecc={e: np.zeros(n) for e in EYES}, horizontal={e: np.zeros(n) for e in EYES},
        vertical={e: np.zeros(n) for e in EYES}, visible={e: np.ones(n, bool) for e in EYES}, label=[None] * n,
        seen={e: np.ones(n, bool) for e in EYES}, error={e: np.zeros((n, 2)) for e in EYES},
        q={j: np.zeros(n) for j in JOINTS}, command={j: nan() for j in JOINTS}, u_fb={j: nan() for j in JOINTS},
        u_nn={j: nan() for j in JOINTS}, dominance={j: np.zeros(n) for j in JOINTS},
        kind={j: [""] * n for j in JOINTS})


def old_coordination(data: RunData, release_s: float) -> dict[str, float]:
    """The metric the report used before: per-frame velocities, and a transient measured
    against the run's own final vibration level."""
    per = 30
    pan = data.q["pan"]
    verg = (data.q["vergence_left"] + data.q["vergence_right"]) / 2
    jerk = np.abs(np.diff(pan, 2))
    starts = list(range(0, len(jerk) - per + 1, per))
    level = np.array([np.sqrt(np.nanmean(jerk[s:s + per] ** 2)) for s in starts])
    times = np.array([data.t[s + per // 2] for s in starts])
    after = times >= release_s
    final = level[times >= times[-1] - (times[-1] - release_s) / 4]
    settled = np.flatnonzero(after & (level <= 1.5 * float(np.median(final))))
    settle_s = float(times[settled[0]] - release_s)
    w = data.t >= release_s + settle_s
    vp, vv = np.diff(pan)[w[1:]], np.diff(verg)[w[1:]]
    return {"transient_s": settle_s, "correlation": float(np.corrcoef(vp, vv)[0, 1])}


def test_a_vibration_the_eyes_cancel_is_not_coordination():
    # Pan is released at 10 s and vibrates at 3° every other frame for good; the eyes
    # counter-vibrate exactly (the image stays still) and do all the tracking themselves.
    n, release = int(40 * FPS), 10.0
    data = run_data(n)
    k = np.arange(n)
    vib = np.where(data.t >= release, math.radians(3.0) * (-1.0) ** k, 0.0)
    track = math.radians(10.0) * np.sin(2 * math.pi * 0.4 * data.t)
    data.q["pan"] = vib
    data.q["vergence_left"] = data.q["vergence_right"] = track - vib
    old = old_coordination(data, release)
    assert old["correlation"] < -0.9  # the old row read "conjugate, VOR-like"
    assert old["transient_s"] < 2.0  # and a vibration that never dies as a short transient
    new = coordination(data, release)
    assert new["transient_s"] == math.inf  # never
    assert new["pan_vibration_last_5s_deg"] == pytest.approx(3.0, rel=0.05)
    assert new["gaze_vibration_last_5s_deg"] < 0.01  # the image does not see it
    assert abs(new["pan_share_of_gaze"]) < 0.05  # pan takes none of the gaze motion
    assert math.isnan(new["lowpass_pan_vergence_correlation"]) or abs(new["lowpass_pan_vergence_correlation"]) < 0.2


def test_real_coordination_is_seen_as_such():
    # Pan takes 40 % of a smooth gaze motion, the eyes 60 %; a vibration dies out 3 s after
    # the release.
    n, release = int(40 * FPS), 10.0
    data = run_data(n)
    k = np.arange(n)
    gaze = math.radians(20.0) * np.sin(2 * math.pi * 0.3 * data.t)
    decay = np.where(data.t >= release, np.exp(-(data.t - release) / 0.6), 0.0)
    vib = math.radians(2.0) * decay * (-1.0) ** k
    data.q["pan"] = np.where(data.t >= release, 0.4 * gaze, 0.0) + vib
    data.q["vergence_left"] = data.q["vergence_right"] = gaze - data.q["pan"]
    new = coordination(data, release)
    assert 1.0 <= new["transient_s"] <= 4.0
    assert new["pan_share_of_gaze"] == pytest.approx(0.4, abs=0.05)
    assert new["null_space_drift_deg"] < 0.5
    assert new["lowpass_pan_vergence_correlation"] > 0.9  # both follow the gaze, same sign


def test_null_space_drift_is_measured():
    # The gaze stays put while pan creeps 8° and the eyes creep back by as much.
    n = int(30 * FPS)
    data = run_data(n)
    creep = math.radians(8.0) * data.t / data.t[-1]
    gaze = math.radians(5.0) * np.sin(2 * math.pi * 0.5 * data.t)
    data.q["pan"] = 0.3 * gaze + creep
    data.q["vergence_left"] = data.q["vergence_right"] = gaze - data.q["pan"]
    assert coordination(data, 0.0)["null_space_drift_deg"] == pytest.approx(8.0, rel=0.15)


def test_period2_amplitude_ignores_smooth_motion():
    t = np.arange(300) / FPS
    smooth = math.radians(25.0) * np.sin(2 * math.pi * 0.5 * t)
    assert np.nanmax(np.degrees(period2_amplitude(smooth))) < 0.02
    vib = math.radians(0.5) * (-1.0) ** np.arange(300)
    assert np.nanmedian(np.degrees(period2_amplitude(smooth + vib))) == pytest.approx(0.5, rel=0.05)


def test_a_large_network_is_not_a_helpful_one():
    # The network's share passes 0.5 at 1 s, but the adaptive eye tracks worse than the
    # linear one until 20 s.
    n = int(40 * FPS)
    data = run_data(n)
    data.dominance["vergence_right"] = np.clip(data.t / 2.0, 0, 1)
    data.error["left"][:, 0] = 30.0
    data.error["right"][:, 0] = np.where(data.t < 20.0, 45.0, 10.0)
    assert dominance_time(data, "vergence_right") == pytest.approx(1.0, abs=0.05)
    assert helps_from(data) == pytest.approx(20.0, abs=1.0)
    data.error["right"][-30:, 0] = 45.0  # worse again at the end: it never helps for good
    assert helps_from(data) == math.inf
    data.error["right"][:, 0] = 10.0  # better from the first frame: from the run's start, not before it
    assert helps_from(data) == data.t[0]


def test_never_is_judged_on_the_worst_seed():
    seeds = [{"fixation": {"residual_max_deg_right": v}} for v in (1.5, 1.6, 1.7, 1.8, 2.3)]
    stat = report.aggregate(seeds)["fixation"]["residual_max_deg_right"]
    row = next(r for r in report.ROWS if r.name == "residual_max_deg_right")
    assert stat["median"] <= 2.0  # the median alone would say "never above 2°"
    assert row.value(stat) == 2.3 and row.met(stat) == "**no**"


def test_never_counts_in_the_median_and_survives_json():
    stat = report.aggregate([{"c": {"transient_s": v}} for v in (3.0, math.inf, math.inf)])["c"]["transient_s"]
    assert stat["median"] == math.inf and stat["max"] == math.inf and stat["seeds"] == 3
    assert report.jsonable(stat)["median"] == "inf"
    assert report._fmt(math.inf) == "never"


def flash_run(frames_learning: int, frames_probe: int, n_flashes: int = 20, probe_from: int = 10,
              never: int = 0) -> RunData:
    """Flashes of 20° horizontal, 30 frames each, every 45 frames; acquisition takes
    ``frames_learning`` frames before flash ``probe_from`` and ``frames_probe`` after; the last
    ``never`` flashes are never acquired by the right eye."""
    per, n = 45, 45 * n_flashes + 10
    data = run_data(n)
    for i in range(n_flashes):
        k0 = 5 + i * per
        took = frames_learning if i < probe_from else frames_probe
        for e in EYES:
            ecc = np.full(30, 1.0)
            acquire = took if e == "right" else 12
            if e == "right" and i >= n_flashes - never:
                acquire = 30
            ecc[:acquire] = np.linspace(20.0, 3.0, acquire)
            data.ecc[e][k0:k0 + 30] = ecc
            data.horizontal[e][k0:k0 + 30] = np.radians(ecc)
        data.label[k0:k0 + 30] = [f"flash{i}"] * 30
        data.kind["vergence_right"][k0] = "position"
        data.command["vergence_right"][k0] = -math.radians(20.0) * (0.5 if i < probe_from else 0.95)
    return data


def test_probe_phase_scores_learned_behaviour_and_counts_misses():
    data = flash_run(frames_learning=10, frames_probe=3, never=2)
    probe_s = data.t[5 + 10 * 45]
    every = acquisitions(data)
    old_median = float(np.median([a.frames["right"] for a in every if math.isfinite(a.frames["right"])]))
    probe = acquisitions(data, probe_s)
    assert len(every) == 20 and len(probe) == 10
    assert old_median == 10.0  # learning and learned mixed (misses dropped): the learned 3 is hidden
    assert float(np.median([a.frames["right"] for a in probe])) == 3.0
    assert sum(not math.isfinite(a.frames["right"]) for a in probe) == 2
    assert [a.first_gain for a in probe] == pytest.approx([0.95] * 10)
    assert all(a.floor["right"] == 3.0 for a in probe)  # 20°, horizontal: the physical floor


def test_physical_floor_uses_the_plant_timing_and_speeds():
    assert floor_frames(0.0, 0.0) == 0.0
    assert floor_frames(math.radians(2.0), 0.0) == 0.0
    assert floor_frames(math.radians(20.0), 0.0) == 3.0  # 50 ms + 17.5° at 600 °/s
    assert floor_frames(0.0, math.radians(20.0)) == 5.0  # 50 ms + 17.5° at 200 °/s (tilt)
    assert floor_frames(math.radians(40.0), 0.0) == 4.0


def write_recording(path, data: RunData, head: str = "syn") -> None:
    """``data`` as a real recording: the plant's ground truth, vision's observations and the
    controllers' diagnostics, through the recorder's own MCAP writer."""
    from escher.schemas.codec import encode
    from escher.schemas.messages import EyeTruth, FelDiagnostics, GroundTruth, TargetObservation
    from escher.services.recorder.mcapio import McapFile, entries_for, to_ns

    out = McapFile(path, chunk_size=1 << 20, metadata={})
    for k in range(data.frames):
        t = float(data.t[k])
        eyes = {e: EyeTruth(visible=True, horizontal=float(data.horizontal[e][k]),
                            vertical=float(data.vertical[e][k]), eccentricity=math.radians(float(data.ecc[e][k])),
                            distance=1.5) for e in EYES}
        messages = [(f"escher/{head}/plant/truth", GroundTruth(
            t=t, frame=k, present=True, eyes=eyes, joints={j: float(data.q[j][k]) for j in JOINTS}))]
        for e in EYES:
            ex, ey = (float(v) for v in data.error[e][k])
            messages.append((f"escher/{head}/vision/{e}/target", TargetObservation(
                t=t, frame=k, eye=e, seen=True, centroid=(239.5 + ex, 239.5 + ey), error=(ex, ey))))
        messages.append((f"escher/{head}/joint/vergence_right/diagnostics", FelDiagnostics(
            t=t, frame=k, joint="vergence_right", mode="adaptive", signal=0.0, u_fb=0.0, u_nn=0.0,
            dominance=float(data.dominance["vergence_right"][k]), weight_norm=1.0, learning_rate=0.02,
            learning=True)))
        for key, message in messages:
            out.write(entries_for(key, message, encode(message), to_ns(t)), to_ns(t))
    out.close()


def test_the_replaced_metrics_read_the_same_from_a_real_recording(tmp_path):
    # The vibration the eyes cancel, and the large-but-harmful network, written as an MCAP
    # recording and scored from the file, as `escher analyze` does.
    from escher.services.experiment.score import load

    n, release = int(30 * FPS), 10.0
    data = run_data(n)
    vib = np.where(data.t >= release, math.radians(3.0) * (-1.0) ** np.arange(n), 0.0)
    data.q["pan"] = vib
    data.q["vergence_left"] = data.q["vergence_right"] = math.radians(10.0) * np.sin(2 * math.pi * 0.4 * data.t) - vib
    data.dominance["vergence_right"] = np.clip(data.t / 2.0, 0, 1)
    data.error["left"][:, 0] = 30.0
    data.error["right"][:, 0] = np.where(data.t < 20.0, 45.0, 10.0)
    write_recording(tmp_path / "run.mcap", data)
    read = load(tmp_path / "run.mcap")
    assert read.frames == n and not read.problems
    assert old_coordination(read, release)["correlation"] < -0.9
    new = coordination(read, release)
    assert new["transient_s"] == math.inf and abs(new["pan_share_of_gaze"]) < 0.05
    assert dominance_time(read, "vergence_right") == pytest.approx(1.0, abs=0.05)
    assert helps_from(read) == pytest.approx(20.0, abs=1.0)


def test_a_figure_at_its_goal_but_for_rounding_meets_it():
    row = next(r for r in report.ROWS if r.name == "ratio_over_floor_ratio")
    assert row.goal == 0.9 and row.cmp == "ge"
    exact = 3.8 / (38 / 9)  # 0.9, as a float: 0.8999999999999999
    assert exact < 0.9 and row.met({"median": exact}) == "yes"
    assert row.met({"median": 0.8999}) == "**no**"
