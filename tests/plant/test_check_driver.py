"""The driver seam's checker: the simulated head conforms, and drivers that break the
seam in one way each are caught (as a real head's driver would be, before hardware)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from escher.services.plant.check_driver import check_driver
from escher.services.plant.driver import SimDriver
from escher.services.plant.stimuli import Scenario, SmoothLight


def _sim() -> SimDriver:
    return SimDriver(Scenario(name="check", seed=0, duration_s=10.0, stimulus=SmoothLight()))


def test_the_simulated_head_conforms():
    driver = _sim()
    try:
        assert check_driver(driver) == []
    finally:
        driver.close()


class _Unclipped(SimDriver):
    def command(self, joint: str, kind: str, value: float) -> float:
        super().command(joint, kind, value)
        return value  # says it applied what it was given


class _TakesNaN(SimDriver):
    def command(self, joint: str, kind: str, value: float) -> float:
        return 0.0 if math.isnan(value) else super().command(joint, kind, value)


class _Slow(SimDriver):
    def command(self, joint: str, kind: str, value: float) -> float:
        if kind == "position":
            q = self.read_joints()[joint].q
            value = q + 0.25 * (value - q)  # a servo that gets a quarter of the way
        return super().command(joint, kind, value)


class _Colour(SimDriver):
    def grab(self) -> dict[str, np.ndarray]:
        return {eye: np.dstack([image] * 3) for eye, image in super().grab().items()}


@pytest.mark.parametrize(("broken", "problem"), [
    (_Unclipped, "beyond the range was applied"),
    (_TakesNaN, "NaN command was accepted"),
    (_Slow, "step reached"),
    (_Colour, "2-D uint8 image"),
])
def test_a_driver_that_breaks_the_seam_is_caught(broken: type[SimDriver], problem: str):
    driver = broken(Scenario(name="check", seed=0, duration_s=10.0, stimulus=SmoothLight()))
    try:
        problems = check_driver(driver)
    finally:
        driver.close()
    assert any(problem in p for p in problems), problems
