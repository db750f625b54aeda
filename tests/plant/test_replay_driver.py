"""The replay driver: a fake head of recorded images and ideal servos, on the driver seam."""

from __future__ import annotations

import math
import os
import subprocess
import sys

import numpy as np
import pytest

from escher.check import check_service
from escher.errors import ConfigError
from escher.schemas.messages import EYES
from escher.services.plant.check_driver import check_driver
from escher.services.plant.replay import SAMPLE, ReplayDriver, recorded_images
from escher.services.plant.spec import SPEC

PERIOD = 1 / 30


@pytest.fixture(scope="module")
def recorded():
    return recorded_images(SAMPLE)


def test_it_conforms_to_the_driver_seam():
    assert check_driver(ReplayDriver(SAMPLE), period=PERIOD) == []


def test_each_eye_sees_the_newest_recorded_image_and_the_recording_loops(recorded):
    driver = ReplayDriver(SAMPLE)
    times, images = recorded["left"]
    assert len(times) == 15 and times[0] == 0.0
    seen = []
    for k in range(120):  # 4 s of a 2.83 s recording: once round and on
        driver.advance_to(k * PERIOD)
        seen.append(driver.grab())
    np.testing.assert_array_equal(seen[0]["left"], images[0])
    np.testing.assert_array_equal(seen[7]["left"], images[1])  # 0.233 s: the image of 0.2 s
    np.testing.assert_array_equal(seen[13]["right"], recorded["right"][1][2])  # 0.433 s: the image of 0.4 s
    span = driver._span
    k = math.ceil(span / PERIOD)
    np.testing.assert_array_equal(seen[k]["left"], images[0])  # round again
    assert not np.array_equal(images[0], images[-1])
    assert all(s[e].dtype == np.uint8 and s[e].ndim == 2 for s in seen for e in EYES)


def test_joints_are_speed_limited_servos_held_by_the_watchdog():
    driver = ReplayDriver(SAMPLE)
    lim = driver.limits()["pan"]
    assert driver.command("pan", "position", 10.0) == lim.upper  # clipped, and said so
    driver.advance_to(PERIOD)
    reading = driver.read_joints()["pan"]
    assert reading.q == pytest.approx(lim.max_speed * PERIOD)  # as far as its speed allows
    assert reading.qdot == pytest.approx(lim.max_speed) and not reading.held
    driver.command("tilt", "velocity", 0.5)
    for k in range(2, 6):
        driver.advance_to(k * PERIOD)
    assert driver.read_joints()["tilt"].q == pytest.approx(0.5 * 4 * PERIOD)
    with pytest.raises(ValueError, match="finite"):
        driver.command("tilt", "position", math.inf)
    with pytest.raises(ValueError, match="expected 'position' or 'velocity'"):
        driver.command("tilt", "torque", 0.0)
    # no commands for longer than the watchdog: held where they were, velocity and all
    for k in range(6, 6 + 10):
        driver.advance_to(k * PERIOD)
    held = driver.read_joints()
    assert all(r.held for r in held.values())
    q = held["tilt"].q
    driver.advance_to(20 * PERIOD)
    assert driver.read_joints()["tilt"].q == q and driver.read_joints()["tilt"].qdot == 0.0
    assert driver.truth(20) is None  # the recorded scene does not answer this head


def test_a_recording_without_camera_images_or_no_recording_is_one_clear_error(tmp_path):
    from escher.schemas.codec import encode
    from escher.schemas.messages import Clock
    from escher.services.recorder.mcapio import McapFile, entries_for, to_ns

    bare = tmp_path / "bare.mcap"  # a complete recording, of the clock only
    out = McapFile(bare, chunk_size=1 << 16, metadata={})
    for k in range(3):
        clock = Clock(t=k / 30, frame=k, clock="lockstep", period=1 / 30, wall=0.0)
        payload = encode(clock)
        out.write(entries_for("escher/h/clock", clock, payload, to_ns(k / 30)), to_ns(k / 30))
    out.close()
    with pytest.raises(ConfigError, match="no plant/camera images for the left and right eye"):
        ReplayDriver(bare)
    garbage = tmp_path / "garbage.mcap"
    garbage.write_bytes(b"\x89MCAP0\r\n")  # the magic, and nothing after it
    with pytest.raises(ConfigError, match="not a readable MCAP recording"):
        ReplayDriver(garbage)


def test_the_plant_runs_on_it_and_check_driver_says_it_conforms():
    report = check_service(SPEC, [*SPEC.check_args, "--driver", "escher.services.plant.replay:driver"])
    assert report.ok, str(report)
    assert report.published.get("plant/joints", 0) >= 3 and report.published.get("plant/camera/left", 0) >= 1
    done = subprocess.run([sys.executable, "-m", "escher.cli", "run", "plant", "--driver",
                           "escher.services.plant.replay:driver", "--check-driver"],
                          capture_output=True, text=True, timeout=120, check=False)
    assert done.returncode == 0 and "conforms" in done.stdout, done.stdout + done.stderr
    missing = subprocess.run([sys.executable, "-m", "escher.cli", "run", "plant", "--driver",
                              "escher.services.plant.replay:driver", "--check-driver"],
                             env={**os.environ, "ESCHER_REPLAY": "/nonexistent.mcap"},
                             capture_output=True, text=True, timeout=120, check=False)
    assert missing.returncode == 2 and "no such recording" in missing.stderr, missing.stderr
