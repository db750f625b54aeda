"""VisionCore's contract: bad frames refused and counted without harm, seeded determinism,
re-processing of recorded frames, configuration, flow resets."""

from __future__ import annotations

import math

import numpy as np
import pytest

from escher.schemas.messages import Frame
from escher.services.optics.lens import LensModel
from escher.services.vision.core import BadFrame, VisionConfig, VisionCore, reprocess
from escher.services.vision.egomotion import Optics
from escher.services.vision.scenes import Scene, light, rest_joints

DT = 1 / 30


def sweep(scene: Scene, frames: int, eye: str = "left", start: int = 0) -> list[Frame]:
    """Frames of a panning head with a light in the fovea."""
    point = scene.point_at(eye, rest_joints(), 0.5, 0.5, distance=20.0)
    out = []
    for k in range(start, start + frames):
        q = rest_joints(pan=10 * math.sin(2 * math.pi * 0.5 * k * DT))
        out.append(scene.frame(eye, q, [light(point)], t=k * DT, index=k)[0])
    return out


def bad_frames(good: Frame) -> dict[str, Frame]:
    """Frames that must be refused, by reason (model_construct skips the schema's checks,
    as a buggy producer or a damaged recording might)."""
    header = good.model_dump()
    return {
        "empty": good.model_copy(update={"data": b""}),
        "buffer": Frame.model_construct(**{**header, "data": good.data[:-7]}),
        "size": Frame(**{**header, "width": 240, "height": 240, "step": 240}, data=bytes(240 * 240)),
        "eye": good.model_copy(update={"eye": "right"}),
    }


def test_bad_frames_are_refused_counted_and_leave_the_flow_state_alone(scene: Scene):
    frames = sweep(scene, 4)
    core, reference = VisionCore("left"), VisionCore("left")
    for f in frames[:2]:
        core.process(f)
        reference.process(f)
    for reason, bad in bad_frames(frames[2]).items():
        with pytest.raises(BadFrame) as info:
            core.process(bad)
        assert info.value.reason == reason and isinstance(info.value, ValueError)
    assert core.rejected == {"empty": 1, "buffer": 1, "size": 1, "eye": 1}
    for f in frames[2:]:  # the next good frames are processed exactly as without the bad ones
        assert core.process(f) == reference.process(f)
    assert core.processed == 4
    assert core.process(frames[-1]).features == 0  # same t again: no flow, and no crash


def test_two_runs_with_one_seed_are_identical(scene: Scene):
    frames = sweep(scene, 12)
    core_a, core_b = VisionCore("left", VisionConfig(seed=3)), VisionCore("left", VisionConfig(seed=3))
    a = [core_a.process(f) for f in frames]
    b = [core_b.process(f) for f in frames]
    assert a == b
    assert all(o.features > 10 and o.inlier_ratio > 0.5 for o in a[1:])


def test_reprocess_runs_both_eyes_of_a_recording_like_the_live_cores(scene: Scene):
    left, right = sweep(scene, 6, "left"), sweep(scene, 6, "right")
    recording: list[Frame] = []
    for fl, fr in zip(left, right, strict=True):
        recording += [fl, fr]
    recording.insert(5, left[2].model_copy(update={"data": b""}))
    result = reprocess(recording)
    assert result.rejected == {"empty": 1}
    live_left, live_right = VisionCore("left"), VisionCore("right")
    assert [o for o in result.observations if o.eye == "left"] == [live_left.process(f) for f in left]
    assert [o for o in result.observations if o.eye == "right"] == [live_right.process(f) for f in right]
    assert [o.frame for o in result.observations[:4]] == [0, 0, 1, 1]


def test_a_gap_or_a_clock_going_back_resets_the_flow(scene: Scene):
    frames = sweep(scene, 3)
    core = VisionCore("left", VisionConfig(max_dt=0.2))
    core.process(frames[0])
    assert core.process(frames[1]).features > 0
    late = frames[2].model_copy(update={"t": frames[1].t + 0.5})
    obs = core.process(late)
    assert obs.features == 0 and obs.target_flow == (0.0, 0.0) and obs.seen
    back = frames[0].model_copy(update={"t": 0.0})
    assert core.process(back).features == 0


def test_a_new_frame_size_needs_a_new_config_and_then_just_works():
    config = VisionConfig().updated({"width": 320, "height": 240})
    core = VisionCore("left", config)
    rng = np.random.default_rng(0)
    img = rng.integers(0, 150, size=(240, 320), dtype=np.uint8)
    img[100:103, 200:203] = 255
    for k in range(3):
        shifted = np.roll(img, k, axis=1)
        obs = core.process(Frame(t=k * DT, frame=k, eye="left", width=320, height=240, step=320,
                                 data=shifted.tobytes()))
        assert obs.seen and obs.centroid == pytest.approx((201.0 + k, 101.0))
    with pytest.raises(BadFrame):
        core.process(Frame(t=1.0, frame=9, eye="left", width=480, height=480, step=480, data=bytes(480 * 480)))


def test_rgb_and_padded_rows_are_accepted(scene: Scene):
    grey = sweep(scene, 1)[0]
    img = np.frombuffer(grey.data, np.uint8).reshape(480, 480)
    padded = np.zeros((480, 496), np.uint8)
    padded[:, :480] = img
    rgb = np.repeat(img[:, :, None], 3, axis=2)
    ref = VisionCore("left").process(grey)
    h = grey.model_dump()
    for frame in (Frame(**{**h, "step": 496}, data=padded.tobytes()),
                  Frame(**{**h, "encoding": "rgb8", "step": 480 * 3}, data=rgb.tobytes())):
        obs = VisionCore("left").process(frame)
        assert obs.centroid == pytest.approx(ref.centroid, abs=0.02)


def test_config_refuses_unknown_or_invalid_parameters():
    with pytest.raises(ValueError, match="unknown parameters"):
        VisionConfig().updated({"treshold": 10})
    with pytest.raises(ValueError):
        VisionConfig().updated({"threshold": 300})
    assert VisionConfig().updated({"threshold": 180}).threshold == 180


def test_fast_optics_tables_agree_with_the_lens_model():
    lens = LensModel()
    optics = Optics(lens)
    rng = np.random.default_rng(1)
    theta = np.radians(rng.uniform(0, 59.9, 500))
    phi = rng.uniform(0, 2 * np.pi, 500)
    d = np.stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)], axis=1)
    u0, v0, _ = lens.project(d)
    u1, v1, ok = optics.project(d)
    assert ok.all() and np.abs(u1 - u0).max() < 1e-3 and np.abs(v1 - v0).max() < 1e-3
    back = optics.unproject(u0, v0)
    assert np.abs(back - d).max() < 1e-5
