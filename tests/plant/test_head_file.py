"""The plant runs the head a description file names: its geometry, its speeds, its lens."""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np
import pytest

from escher.bus import MemoryBus
from escher.node import Node
from escher.schemas import codec
from escher.schemas.messages import EYES, Frame, GroundTruth
from escher.services.optics import HeadDescription, load_head
from escher.services.optics.kinematics import eye_pose
from escher.services.plant import service as plant_service
from escher.services.plant.driver import SimDriver
from escher.services.plant.stimuli import FixedLight, Scenario

HEADS = Path(__file__).resolve().parents[2] / "deploy" / "heads"
LIGHT = FixedLight().position


def plant_args(*argv: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    plant_service.add_arguments(parser)
    return parser.parse_args(list(argv))


def first_frame(*argv: str) -> tuple[dict[str, np.ndarray], GroundTruth]:
    """Frame 0 of ``escher run plant --stimulus fixed_light ARGV`` on the in-memory bus."""
    net = MemoryBus()
    watcher = net.attach()
    frames: dict[str, Frame] = {}
    truths: list[GroundTruth] = []
    watcher.subscribe("escher/h/plant/camera/*", lambda k, p: frames.setdefault(codec.decode(p, Frame).eye,
                                                                                codec.decode(p, Frame)))
    watcher.subscribe("escher/h/plant/truth", lambda k, p: truths.append(codec.decode(p, GroundTruth)))
    args = plant_args("--frames", "1", "--stimulus", "fixed_light", *argv)
    assert plant_service.run(Node("plant", "h", net.attach()), args) == 0
    images = {eye: np.frombuffer(f.data, np.uint8).reshape(f.height, f.step)[:, : f.width]
              for eye, f in frames.items()}
    return images, truths[0]


def centroid(image: np.ndarray) -> tuple[float, float]:
    ys, xs = np.nonzero(image >= 200)
    w = image[ys, xs].astype(float)
    return float((xs * w).sum() / w.sum()), float((ys * w).sum() / w.sum())


def expected_pixel(described: HeadDescription, eye: str) -> tuple[float, float]:
    q0 = described.head.initial_q
    position, rotation = eye_pose(described.head, q0, eye)
    u, v, visible = described.lens.project(rotation.T @ (np.asarray(LIGHT) - position))
    assert bool(visible)
    return float(u), float(v)


@pytest.mark.parametrize("name", ["wide_baseline", "small_fast"])
def test_the_plant_renders_through_the_head_files_geometry_and_lens(name):
    """A wider (narrower) baseline puts the light further from (nearer to) each eye's axis,
    and another lens images it at another radius: the rendered light sits where the file's
    kinematics and lens put it, not where ESCHeR's do."""
    variant = load_head(HEADS / f"{name}.yaml")
    images, truth = first_frame("--head-file", str(HEADS / f"{name}.yaml"))
    default_images, default_truth = first_frame()
    for eye in EYES:
        want, escher = expected_pixel(variant, eye), expected_pixel(HeadDescription(), eye)
        assert abs(want[0] - escher[0]) > 5, (want, escher)  # the variant is really another head
        seen = centroid(images[eye])
        assert seen == pytest.approx(want, abs=0.3)
        assert truth.eyes[eye].pixel == pytest.approx(want, abs=1e-3)  # PyBullet poses: float32
        assert centroid(default_images[eye]) == pytest.approx(escher, abs=0.3)
        assert default_truth.eyes[eye].pixel == pytest.approx(escher, abs=1e-3)


def test_the_eyes_sit_where_the_baseline_says():
    for described in (HeadDescription(), load_head(HEADS / "wide_baseline.yaml")):
        driver = SimDriver(Scenario(stimulus=FixedLight()), described.head, described.lens)
        try:
            left, right = (driver.head.eye_pose(eye).position for eye in EYES)
        finally:
            driver.close()
        assert np.linalg.norm(left - right) == pytest.approx(described.head.baseline, abs=1e-6)


def frames_to_reach(head_file: str | None, target_deg: float) -> tuple[float, int]:
    """(angle after one frame, frames until reached) of a vergence position move from rest,
    in the plant that ``--head-file head_file`` builds."""
    argv = ["--head-file", head_file] if head_file else []
    described = plant_service.head_from_args(plant_args(*argv), Scenario())
    driver = SimDriver(Scenario(stimulus=FixedLight()), described.head, described.lens)
    period = 1.0 / described.head.frame_rate_hz
    try:
        driver.command("vergence_right", "position", math.radians(target_deg))
        angles = []
        for k in range(1, 10):
            driver.advance_to(k * period)
            angles.append(math.degrees(driver.read_joints()["vergence_right"].q))
    finally:
        driver.close()
    reached = next(k for k, a in enumerate(angles, start=1) if abs(a - target_deg) < 0.05)
    return angles[0], reached


@pytest.mark.parametrize("name, speed_deg_s, frames", [
    ("escher", 600.0, 2),
    ("wide_baseline", 450.0, 3),
    ("small_fast", 850.0, 2),
])
def test_a_position_move_takes_as_long_as_the_head_files_speed_limit_says(name, speed_deg_s, frames):
    """35 deg from rest: at the speed limit until the last frame's tick before 33.3 ms (16
    servo ticks of 2 ms), then the rest; at 450 deg/s that takes a frame more."""
    assert load_head(HEADS / f"{name}.yaml").head.limits["vergence_right"].max_speed_deg_s == speed_deg_s
    first, reached = frames_to_reach(str(HEADS / f"{name}.yaml"), 35.0)
    assert first == pytest.approx(speed_deg_s * 16 * 0.002, abs=0.05)
    assert reached == frames


def test_a_scenario_names_its_head_and_the_flag_overrides_it(tmp_path):
    (tmp_path / "heads").mkdir()
    (tmp_path / "heads" / "mine.yaml").write_text("name: mine\nhead: {baseline: 0.08}\n")
    (tmp_path / "scenario.yaml").write_text("name: s\nstimulus: {kind: fixed_light}\nhead: heads/mine.yaml\n")
    scenario = Scenario.from_file(tmp_path / "scenario.yaml")  # the path is the file's folder's
    driver = SimDriver(scenario)
    try:
        assert driver.head.config.baseline == 0.08
    finally:
        driver.close()
    args = plant_args("--scenario", str(tmp_path / "scenario.yaml"))
    assert plant_service.head_from_args(args, scenario).name == "mine"
    args = plant_args("--scenario", str(tmp_path / "scenario.yaml"), "--head-file", str(HEADS / "small_fast.yaml"))
    assert plant_service.head_from_args(args, scenario).name == "small_fast"
    inline = Scenario(stimulus=FixedLight(), head=load_head(HEADS / "wide_baseline.yaml"))
    assert Scenario.model_validate_json(inline.model_dump_json()) == inline


def test_fps_is_the_heads_frame_rate_unless_given():
    assert plant_service.head_from_args(plant_args(), Scenario()) == HeadDescription()
    faster = plant_service.head_from_args(plant_args("--fps", "60"), Scenario())
    assert faster.head.frame_rate_hz == 60.0
    assert faster.head.model_copy(update={"frame_rate_hz": 30.0}) == HeadDescription().head


def test_an_unnamed_head_leaves_the_dumped_scenario_as_it_was():
    dumped = Scenario(stimulus=FixedLight()).model_dump(mode="json")
    assert "head" not in dumped
    assert set(dumped) == {"name", "seed", "duration_s", "stimulus"}
