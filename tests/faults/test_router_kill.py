"""SIGKILL the router mid-run: the launcher restarts it, every client reconnects on its
own (Zenoh's client retry), the liveliness tokens come back, and the loop resumes.

Nothing learned is lost (the weights live in the controllers, which never stop). The
lockstep plant holds its clock while the router is away (:mod:`escher.lockstep`), so
no simulated time passes unobserved: no joint is ever held by the watchdog, and the
recording lacks only the frames that were in flight when the router died.
"""

from __future__ import annotations

import numpy as np
import pytest
from fault_support import HeadStack, Probe, load_series

from escher.node import query_config
from escher.schemas.messages import JOINTS

LEARN_S = 10.0
# The realtime test's restart delay. With 0.2 s a quick machine had the router back and
# every client reconnected in about 0.3 s, so the watchdog (0.2 s) held only 3 frames; a
# 1 s delay makes the outage long enough to be measured on any machine.
REALTIME_BACKOFF_S = 1.0


@pytest.mark.timeout(300)
def test_a_killed_router_is_restarted_and_the_head_resumes(stack: HeadStack):
    stack.up()
    probe = Probe(stack.bus, stack.head)
    try:
        probe.wait_frame(int(LEARN_S * 30))
        before = stack.controller_params()
        stack.kill("router")
        killed_at = probe.frame
        stack.restarted("router", 1)
        probe.wait_frame(killed_at + 90, timeout=120)  # the test's own client reconnected too
        for name in stack.state():
            stack.restarted(name, 1 if name == "router" else 0)  # every token is back
        after = stack.controller_params()
        plant = query_config(stack.bus, stack.head, "plant").params
        ps = stack.ps()
    finally:
        probe.close()
        stack.down()
    assert {name: row["restarts"] for name, row in ps.items()} == \
        {name: int(name == "router") for name in ps}
    # The controllers kept their weights and went on learning.
    for j in JOINTS:
        assert after[j]["updates"] >= before[j]["updates"] and after[j]["restored_updates"] == 0, j
    assert all(after[j]["updates"] > before[j]["updates"] for j in JOINTS if j != "pan")
    assert plant["router_outages"] == 1
    series = load_series(stack.recordings())
    missing = np.flatnonzero(~series.truth)
    # The plant held its clock: sim time did not run on while nobody could hear it.
    for joint in JOINTS:  # (every joint is held until its first command applies, at frame 2)
        assert not series.held[joint][3:].any(), f"{joint} was held by the watchdog"
    unanswered = {j: int((~series.commanded[j] & series.truth).sum()) for j in JOINTS}
    print(f"router outage: plant held its clock at frame ~{killed_at}; frames missing from the "
          f"recording: {missing.tolist()}; frames without a command: {unanswered}; "
          f"lockstep misses {plant['misses']}")
    assert missing.size <= 4
    assert all(n <= 6 for n in unanswered.values())


@pytest.mark.timeout(300)
def test_in_realtime_a_router_outage_costs_its_frames_and_the_head_resumes(stack: HeadStack):
    """On the wall clock the plant keeps time without its router (publishing into the
    void does not block it: nobody is subscribed), so the outage's frames are lost to the
    controllers (the watchdog holds every joint); once the router is back every client
    reconnects and the head goes on learning with the weights it had. The recorder gets
    the outage's frames all the same, from the history the plant's publishers keep."""
    stack.clock = "realtime"
    stack.backoff = REALTIME_BACKOFF_S
    stack.up()
    probe = Probe(stack.bus, stack.head)
    try:
        probe.wait_frame(int(LEARN_S * 30))
        before = stack.controller_params()
        stack.kill("router")
        killed_at = probe.frame
        stack.restarted("router", 1)
        probe.wait_frame(killed_at + 90, timeout=120)
        for name in stack.state():
            stack.restarted(name, 1 if name == "router" else 0)
        probe.wait_frame(probe.frame + 60)
        after = stack.controller_params()
        plant = query_config(stack.bus, stack.head, "plant").params
    finally:
        probe.close()
        stack.down()
    assert plant["router_outages"] == 0, "a realtime plant never holds its clock"
    assert all(after[j]["updates"] > before[j]["updates"] for j in JOINTS if j != "pan")
    series = load_series(stack.recordings())
    # The outage: the frames the watchdog held tilt (no command reached the plant).
    missing = np.flatnonzero(series.held["tilt"][killed_at - 30:]) + killed_at - 30
    assert missing.size >= 10, f"only {missing.size} frames held: was the router away?"
    recovered = series.truth[missing].mean()
    assert recovered >= 0.9, f"the recorder has {recovered:.0%} of the outage's frames"
    last = int(missing[-1])
    for joint in JOINTS:
        assert series.commanded[joint][last + 30:].mean() > 0.8, f"{joint} answers again"
        assert series.held[joint][last + 30:].mean() < 0.2, f"{joint} released by the watchdog"
    held_after = {j: int(series.held[j][last + 1:last + 30].sum()) for j in JOINTS}
    print(f"realtime router outage: frames {int(missing[0])}..{last} ({missing.size} frames, "
          f"{missing.size / 30:.1f} s) held, {recovered:.0%} of them recorded from history; frames still held by the "
          f"watchdog in the second after: {held_after}")
