"""SIGKILL a joint controller mid-run (issue 8, item 4).

The head runs under the launcher in lockstep. Once it has learned, ``fel-tilt`` (the one
joint that moves the eyes vertically) is killed twice: first with its checkpoint on
disk, then with its checkpoint deleted. Each time the plant's watchdog holds the joint,
the launcher restarts the controller, and the recording shows how tracking comes back.

Lockstep keeps the measurement honest on a loaded machine: the barrier drops the dead
participant (its token goes with its link), so the plant runs on in simulated time with
the joint held, and every figure here is simulated time. The restart takes a few wall
seconds, in which the plant simulates a few seconds and the target gets away from the
held eyes; the light moves slowly, as by hand, so that the offset stays within what the
controller learned on (it learns pursuit, not saccades).

What the controller does after the hold is its own dynamics, fault or not, so the
reference is the same head without the fault: lockstep is deterministic for a seed, and
a second run holds tilt over exactly the same frames with the controller alive
(``--schedule held@F,adaptive@B``). Restored from its checkpoint, the restarted
controller tracks as that one does.
"""

from __future__ import annotations

import numpy as np
import pytest
from escher.services.plant.stimuli import SmoothLight
from fault_support import HeadStack, Probe, head_run, load_series, outages, recovery

from escher.node import query_config

LEARN_S = 12.0  # simulated seconds of learning before the first fault
AFTER_S = 10.0  # simulated seconds watched after each controller is back
LIGHT = SmoothLight(amplitude_deg=10.0, freq_hz=(0.05, 0.15))
WATCHDOG_FRAMES = 7  # 200 ms at 30 Hz, plus the frame in flight


def _tilt_error(series) -> np.ndarray:
    """The tilt's tracking error: the target's true vertical angle, mean of both eyes, deg."""
    return (np.abs(series.vertical["left"]) + np.abs(series.vertical["right"])) / 2


@pytest.mark.timeout(420)
def test_a_killed_controller_is_held_restarted_and_recovers_from_its_checkpoint(stack: HeadStack, tmp_path):
    stack.run = head_run(light=LIGHT)
    stack.up()
    probe = Probe(stack.bus, stack.head)
    restored = []
    try:
        probe.wait_frame(int(LEARN_S * 30))
        for attempt, keep_checkpoint in enumerate((True, False), start=1):
            assert stack.checkpoint("tilt").is_file(), "the controller checkpoints while it runs"
            seen = len(probe.commands["tilt"])
            stack.kill("ctl-tilt")
            if not keep_checkpoint:
                stack.checkpoint("tilt").unlink()  # dead, so it cannot write it again
            stack.restarted("ctl-tilt", attempt)
            restored.append(query_config(stack.bus, stack.head, "fel-tilt").params["restored_updates"])
            probe.wait(lambda p, seen=seen: len(p.commands["tilt"]) > seen and
                       p.commands["tilt"][-1] > p.commands["tilt"][seen - 1] + 2, 120,
                       "the restarted controller's commands")
            back = probe.commands["tilt"][-1]
            probe.wait_frame(back + int(AFTER_S * 30))
        plant = query_config(stack.bus, stack.head, "plant").params
        ps = stack.ps()
    finally:
        probe.close()
        stack.down()
    log = stack.log("ctl-tilt")
    series = load_series(stack.recordings())
    gaps = outages(series.commanded["tilt"])
    assert len(gaps) == 2, f"two outages of tilt's commands, found {gaps}"
    error = _tilt_error(series)
    reference = _without_the_fault(tmp_path / "no-fault", *gaps[0])
    ends = [gaps[1][0], series.frames]
    for (fault, back), end in zip(gaps, ends, strict=True):
        # (a) The watchdog holds the joint while its controller is down: held, not moving.
        held = series.held["tilt"][fault + WATCHDOG_FRAMES:back]
        assert held.size > 10 and held.all(), f"tilt not held over frames {fault}..{back}"
        q = series.q["tilt"][fault + WATCHDOG_FRAMES:back]
        assert np.ptp(q) < 1e-4, f"the held tilt moved by {np.ptp(q)} rad"
        assert not series.held["tilt"][fault - 150:fault].any() and not series.held["tilt"][back + 4:end].any()
        # The other joints' controllers never stopped answering.
        for joint in ("pan", "vergence_left", "vergence_right"):
            assert series.commanded[joint][fault - 150:end].all(), joint
    # (b) The launcher restarted it, twice (the restarts counted in ps), and nothing else.
    assert {name: row["restarts"] for name, row in ps.items()} == \
        {name: 2 * (name == "ctl-tilt") for name in ps}
    # (c) The first restart restored the checkpoint, the second started afresh: its log
    # and config reply say so, and so does its first frame back (restored: the network
    # dominates at once, as before the fault; fresh: the reflex does).
    assert restored[0] > 100 and restored[1] == 0, restored
    assert "restored" in log and "no checkpoint at" in log, log[-2000:]
    (f1, b1), (f2, b2) = gaps
    dominance = series.dominance["tilt"]
    assert dominance[b1] > 0.3 and dominance[f1 - 1] > 0.3
    assert dominance[b2] < 0.1 and dominance[f2 - 1] > 0.3
    # (d) Tracking comes back: measured in simulated time from the first command back.
    rec1, rec2 = (recovery(error, f, b, end) for (f, b), end in zip(gaps, ends, strict=True))
    ref_error = _tilt_error(reference)
    rec0 = recovery(ref_error, f1, b1, min(f2, reference.frames))
    assert np.array_equal(ref_error[:f1], error[:f1]), "lockstep: the same run up to the fault"
    rms = lambda e: float(np.sqrt(np.nanmean(e[b1:b1 + 150] ** 2)))
    report = "; ".join(
        f"{what}: held over frames {f}..{b} ({(b - f) / 30:.1f} s), peak {r.peak:.1f} deg; back in the "
        f"fovea after {r.reacquired_s:.2f} s, at the pre-fault level ({r.level:.2f} deg) after "
        f"{r.recovered_s:.2f} s" for what, (f, b), r in
        (("killed, with checkpoint", gaps[0], rec1), ("no fault, same hold", gaps[0], rec0),
         ("killed, without checkpoint", gaps[1], rec2))) + (
        f"; RMS error over the 5 s after: {rms(error):.2f} deg killed, {rms(ref_error):.2f} deg no fault; "
        f"lockstep misses {plant['misses']}")
    print(report)
    assert rec1.peak > 2 * rec1.level and rec2.peak > 2 * rec2.level, "the holds cost tracking"
    assert rec1.reacquired_s <= 2.0, report
    # Restored, it is the controller it was: it recovers as the one that never died does.
    # What the fault itself costs is small: the joint coasts to its last command before
    # the watchdog holds it (the living one holds at once), the checkpoint is up to
    # --checkpoint-every old, and the first answer back may come too late for the plant
    # (which did not wait for it: that frame was published before the controller was back).
    # (Not the fovea times: a ringing that peaks near 2.5 deg crosses it in one run, not the other.)
    # (Faster than the reference is no cost: the ringing after a hold phases differently.)
    assert rec1.recovered_s <= rec0.recovered_s + 0.5, report
    assert rms(error) == pytest.approx(rms(ref_error), rel=0.35, abs=0.15), report
    # Started afresh, it has to learn again: much slower back to its pre-fault level.
    assert rec2.recovered_s > rec1.recovered_s + 1.0, report


def _without_the_fault(root, fault: int, back: int):
    """The same head, tilt held over the same frames by its living controller."""
    root.mkdir()
    same = HeadStack(root, run=head_run(light=LIGHT),
                     controller_args={"tilt": f"--schedule held@{fault},adaptive@{back}"})
    try:
        same.up()
        probe = Probe(same.bus, same.head)
        try:
            probe.wait_frame(back + 150)
        finally:
            probe.close()
    finally:
        same.down()
    return load_series(same.recordings())
