"""The frame assembler against parts for far-away frames: forged, stale, or a stream
that jumped. Nothing outside the frames in progress may evict the frame in progress."""

from __future__ import annotations

import argparse
import threading

from escher_support import poll_until, wait_for_token

from escher.bus import MemoryBus
from escher.lockstep import FrameAssembler
from escher.node import Node, query_config
from escher.schemas import codec
from escher.schemas.messages import JointCommand, JointReading, JointState, TargetObservation
from escher.services.fel import service as fel_service

PARTS = ("state", "left", "right")
FAR = 10**6


def _frame(frames: FrameAssembler, k: int) -> dict | None:
    out = None
    for name in PARTS:
        out = frames.add(k, name, (name, k)) or out
    return out


def test_sixteen_far_future_observations_do_not_stop_the_frames():
    frames = FrameAssembler(PARTS)
    for k in range(10):
        assert _frame(frames, k) is not None
    for k in range(FAR, FAR + 8):  # 8 frames, both eyes: 16 valid observations
        assert frames.add(k, "left", "forged") is None
        assert frames.add(k, "right", "forged") is None
    assert frames.out_of_window == 16
    for k in range(10, 40):
        assert _frame(frames, k) == {n: (n, k) for n in PARTS}, f"frame {k} was not handed over"
    assert frames.done == 39 and frames.restarts == 0 and frames.jumps == 0


def test_far_future_parts_before_the_first_frame_cost_nothing_after_it():
    frames = FrameAssembler(PARTS)
    for k in range(FAR, FAR + 8):
        frames.add(k, "left", "forged")
        frames.add(k, "right", "forged")
    # A controller started mid-run: the real frames are far from 0 too.
    handed = [k for k in range(5000, 5030) if _frame(frames, k) is not None]
    assert handed == list(range(5000, 5030))
    assert frames.out_of_window >= 16, "the forged parts were counted"


def test_the_frame_in_progress_survives_a_flood_of_far_parts():
    frames = FrameAssembler(PARTS)
    for k in range(100, 110):
        _frame(frames, k)
    frames.add(110, "state", "real")
    before = frames.out_of_window
    for i in range(1000):  # far ahead and far behind, each its own frame
        frames.add(FAR + i if i % 2 else i % 90, "left", "forged")
    frames.add(110, "left", "real")
    assert frames.add(110, "right", "real") == {"state": "real", "left": "real", "right": "real"}
    assert frames.out_of_window - before == 1000 and frames.restarts == 0


def test_a_stale_part_far_behind_does_not_start_a_new_run():
    frames = FrameAssembler(PARTS)
    for k in range(100):
        _frame(frames, k)
    frames.add(100, "state", "real")
    frames.add(0, "left", "stale")  # not a new run: frame 0 never completes
    frames.add(100, "left", "real")
    assert frames.add(100, "right", "real") is not None
    assert frames.restarts == 0


def test_the_frames_jump_ahead_after_an_outage():
    frames = FrameAssembler(PARTS)
    for k in range(10):
        _frame(frames, k)
    for k in range(10, 100):  # vision away: joint states only, never complete
        assert frames.add(k, "state", k) is None
    assert _frame(frames, 100) is not None, "the first whole frame after the outage"
    assert frames.jumps == 1
    assert [k for k in range(101, 110) if _frame(frames, k)] == list(range(101, 110))


def _args(tmp_path) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    fel_service.add_arguments(parser)
    return parser.parse_args(["--joint", "pan", "--checkpoint", "none", "--mode", "linear"])


def test_a_controller_fed_far_future_observations_answers_every_real_frame(tmp_path):
    net = MemoryBus()
    node = Node("fel-pan", "h", net.attach())
    attacker = net.attach()
    commands: list[int] = []
    attacker.subscribe("escher/h/joint/pan/command",
                       lambda k, p: commands.append(codec.decode(p, JointCommand).frame))
    thread = threading.Thread(target=fel_service.run, args=(node, _args(tmp_path)))
    thread.start()

    def state(k: int) -> bytes:
        return codec.encode(JointState(t=k / 30, frame=k, joints={
            j: JointReading(q=0.0, qdot=0.0) for j in ("pan", "tilt", "vergence_left", "vergence_right")}))

    def obs(k: int, eye: str) -> bytes:
        return codec.encode(TargetObservation(t=k / 30, frame=k, eye=eye, seen=True,
                                              centroid=(250.0, 239.5), error=(10.5, 0.0)))

    def frame(k: int) -> None:
        attacker.put("escher/h/plant/joints", state(k))
        for eye in ("left", "right"):
            attacker.put(f"escher/h/vision/{eye}/target", obs(k, eye))

    try:
        assert wait_for_token(attacker, "escher/h/alive/fel-pan", timeout=10)
        for k in range(5):
            frame(k)
        for k in range(FAR, FAR + 8):
            for eye in ("left", "right"):
                attacker.put(f"escher/h/vision/{eye}/target", obs(k, eye))
        for k in range(5, 30):
            frame(k)
        poll_until(lambda: len(commands) >= 30, 10, "30 commands")
        params = query_config(attacker, "h", "fel-pan").params
    finally:
        node.request_stop()
        thread.join(5)
    assert commands == list(range(30))
    assert params["parts_out_of_window"] == 16
