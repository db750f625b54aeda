"""No command moves a joint outside its limits: the PyBullet head and the plant's core,
fed hypothesis-drawn commands — every kind, huge and tiny values, values just past the
limits, NaN and infinities (refused) — never read a joint angle outside its range, on
any servo tick."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from escher.schemas.messages import JOINTS, MAX_COMMAND, JointCommand
from escher.services.optics.kinematics import HeadConfig
from escher.services.plant.core import PlantCore
from escher.services.plant.driver import SimDriver
from escher.services.plant.head import CommandError, Head
from escher.services.plant.stimuli import FixedLight, Scenario

LIMITS = HeadConfig().limits
SLOW = settings(max_examples=20, deadline=None, derandomize=True, database=None)


def past_limits() -> st.SearchStrategy[float]:
    edges = [v for j in JOINTS for lim in (LIMITS[j],) for v in
             (lim.lower, lim.upper, math.nextafter(lim.lower, -9), math.nextafter(lim.upper, 9), -lim.upper * 1.0001)]
    return st.sampled_from(edges + [1e308, -1e308, 1e6, -1e6, 5e-324, 0.0, 1e-12])


any_value = st.one_of(past_limits(), st.floats(allow_nan=True, allow_infinity=True), st.floats(-10.0, 10.0))
step = st.tuples(st.sampled_from(JOINTS), st.sampled_from(["position", "velocity"]), any_value, st.integers(1, 40))


def outside(q: dict[str, float]) -> list[str]:
    return [f"{j} = {v!r} outside [{LIMITS[j].lower!r}, {LIMITS[j].upper!r}]"
            for j, v in q.items() if not LIMITS[j].lower <= v <= LIMITS[j].upper]


@pytest.fixture(scope="module")
def head():
    with Head() as h:
        yield h


@SLOW
@given(start=st.fixed_dictionaries({j: st.sampled_from([LIMITS[j].lower, LIMITS[j].upper, 0.0]) | st.floats(
           LIMITS[j].lower, LIMITS[j].upper) for j in JOINTS}),
       steps=st.lists(step, min_size=1, max_size=10))
def test_the_head_never_reads_a_joint_outside_its_limits(head, start, steps):
    head.reset_joints(start)
    for joint, mode, value, ticks in steps:
        if math.isfinite(value):
            clipped = head.command(joint, mode, value)
            lim = LIMITS[joint]
            bound = (lim.lower, lim.upper) if mode == "position" else (-lim.max_speed, lim.max_speed)
            assert bound[0] <= clipped <= bound[1]
        else:
            with pytest.raises(CommandError):
                head.command(joint, mode, value)
        for _ in range(ticks):
            head.step()
            assert not outside(head.positions()), (joint, mode, value, outside(head.positions()))
            readings = head.joint_state()
            assert all(LIMITS[j].lower <= r.q <= LIMITS[j].upper for j, r in readings.items())


@pytest.fixture(scope="module")
def core():
    driver = SimDriver(Scenario(stimulus=FixedLight()))
    try:
        yield PlantCore(driver)
    finally:
        driver.close()


command = st.builds(
    lambda j, kind, v: (j, kind, v),
    st.sampled_from(JOINTS), st.sampled_from(["position", "velocity", "hold"]),
    st.one_of(past_limits().filter(lambda v: abs(v) <= MAX_COMMAND), st.floats(-MAX_COMMAND, MAX_COMMAND)))


@SLOW
@given(frames=st.lists(st.lists(command, max_size=4), min_size=1, max_size=6))
def test_the_plant_core_applies_schema_valid_extremes_and_every_captured_frame_is_within_limits(core, frames):
    """Commands go through the plant's own path (submit for a frame, applied at its time +
    delay by the driver); each frame's joint state, frame joints and ground truth stay in range."""
    applied, submitted = core.applied, 0

    def capture() -> int:
        cap = core.capture(wall=0.0)
        readings = {j: r.q for j, r in cap.joints.joints.items()}
        assert not outside(readings), outside(readings)
        for frame in cap.frames.values():
            assert not outside(frame.joints)
        assert not outside(core.truth().joints)
        return cap.clock.frame

    for per_frame in frames:
        k = capture()
        for joint, kind, value in per_frame:
            assert core.submit(JointCommand(t=core.frame_time(k), frame=k, joint=joint, kind=kind, value=value))
            submitted += 1
    capture(), capture()  # the last frame's commands apply 50 ms after it: two frames on
    assert core.applied - applied == submitted and not core.refused
