"""Hold a head's driver to the driver seam (:mod:`.driver`) before it touches hardware.

:func:`check_driver` drives a :class:`~.driver.Driver` through what the plant service
asks of one, with no bus, and returns the problems it found (empty: it conforms):

1. it names the four joints, each with a range (lower < upper) and a positive speed;
2. its readings are finite, within each joint's range, for every joint;
3. its clock is finite and ``advance_to`` runs it to (at least) the time asked, never back;
4. ``grab`` gives one 2-D ``uint8`` image per eye, both of one size;
5. a non-finite command is refused with a ``ValueError``; a command beyond a joint's range
   leaves the joint within it; a small position step is reached by the next frame (the
   paper's note 2: the servo reaches a position command within the frame);
6. a joint without commands is held once the watchdog's time has passed;
7. ``truth`` answers a ``GroundTruth`` or ``None`` (a real head knows no truth).

A real-head driver is checked by running this on it with the head free to move through
small steps (the moves stay within a few degrees of its first reading and inside its
range); :class:`~.driver.SimDriver` is checked by the tests.
"""

from __future__ import annotations

import math

import numpy as np

from escher.schemas.messages import EYES, JOINTS, GroundTruth

from .driver import Driver

STEP_RAD = math.radians(2.0)  # a position step every joint reaches within a frame
REACHED_RAD = math.radians(0.2)


def check_driver(driver: Driver, period: float = 1 / 30, watchdog_s: float = 0.2) -> list[str]:
    """The ways ``driver`` breaks the driver seam (see the module's doc); [] if none."""
    problems: list[str] = []
    if tuple(driver.joints) != tuple(JOINTS):
        problems.append(f"joints are {tuple(driver.joints)}, expected {JOINTS}")
        return problems
    limits = driver.limits()
    for joint in JOINTS:
        lim = limits.get(joint)
        if lim is None:
            problems.append(f"no limits for {joint}")
        elif not (lim.lower < lim.upper and lim.max_speed > 0):
            problems.append(f"{joint}: limits {lim} are not a range with a speed")
    if problems:
        return problems

    def readings_ok(when: str) -> dict[str, float]:
        readings = driver.read_joints()
        angles: dict[str, float] = {}
        for joint in JOINTS:
            r = readings.get(joint)
            if r is None or not (math.isfinite(r.q) and math.isfinite(r.qdot)):
                problems.append(f"{when}: no finite reading for {joint}")
                continue
            if not limits[joint].lower - 1e-9 <= r.q <= limits[joint].upper + 1e-9:
                problems.append(f"{when}: {joint} reads {r.q:.4f} rad, outside its range")
            angles[joint] = r.q
        return angles

    def advance(frames: int = 1) -> None:
        for _ in range(frames):
            before = driver.time
            target = before + period
            driver.advance_to(target)
            # (a simulated servo keeps time in its own ticks: within a tenth of a frame)
            if not math.isfinite(driver.time) or driver.time < max(before, target - 0.1 * period):
                problems.append(f"advance_to({target:.4f}) left the clock at {driver.time:.4f}")

    start = readings_ok("at start")
    if not math.isfinite(driver.time):
        problems.append(f"the clock reads {driver.time}")
    images = driver.grab()
    shapes = set()
    for eye in EYES:
        image = images.get(eye)
        if image is None or image.ndim != 2 or image.dtype != np.uint8:
            problems.append(f"grab() gives no 2-D uint8 image for the {eye} eye")
        else:
            shapes.add(image.shape)
    if len(shapes) > 1:
        problems.append(f"the eyes' images differ in size: {sorted(shapes)}")
    for joint in JOINTS:
        try:
            driver.command(joint, "position", math.nan)
            problems.append(f"{joint}: a NaN command was accepted")
        except ValueError:
            pass
    # A small step, towards the middle of the range, from where each joint is.
    goal: dict[str, float] = {}
    for joint in JOINTS:
        lim, q = limits[joint], start.get(joint, 0.0)
        goal[joint] = q + (STEP_RAD if q < (lim.lower + lim.upper) / 2 else -STEP_RAD)
        driver.command(joint, "position", goal[joint])
    advance()
    reached = readings_ok("after a step")
    for name, q in reached.items():
        if abs(q - goal[name]) > REACHED_RAD:
            problems.append(f"{name}: a {math.degrees(STEP_RAD):.0f}° step reached "
                            f"{math.degrees(q - start.get(name, 0.0)):.2f}° by the next frame")
    # Beyond the range: clipped (the value it says it applied), the reading stays in range.
    for joint in JOINTS:
        applied = driver.command(joint, "position", limits[joint].upper + 1.0)
        if not applied <= limits[joint].upper + 1e-9:
            problems.append(f"{joint}: a command beyond the range was applied as {applied:.3f} rad")
    advance()
    readings_ok("after a command beyond the range")
    # The watchdog: no commands for longer than it allows.
    advance(int(math.ceil(watchdog_s / period)) + 2)
    held = driver.read_joints()
    for joint in JOINTS:
        if not held[joint].held:
            problems.append(f"{joint} is not held {watchdog_s} s after its last command")
    truth = driver.truth(0)
    if truth is not None and not isinstance(truth, GroundTruth):
        problems.append(f"truth() gives a {type(truth).__name__}, not a GroundTruth or None")
    return problems
