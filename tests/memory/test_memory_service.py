"""The memory service's real run() on the in-memory bus: frames in, categories and prototypes out."""

from __future__ import annotations

import argparse
import threading

from escher_support import wait_for_token
from memory_synth import stream

from escher.bus import MemoryBus
from escher.node import Node, query_config
from escher.schemas import codec
from escher.schemas.messages import (
    Category,
    ConfigRequest,
    JointCommand,
    MemoryAnswer,
    Prototype,
    TargetObservation,
)
from escher.services.memory import service as memory_service
from escher.services.memory.pattern import FrameSample


def args_for(tmp_path, *extra: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    memory_service.add_arguments(parser)
    return parser.parse_args(["--state", str(tmp_path / "memory.npz"), *extra])


def publish(bus, frames) -> None:
    for f in frames:
        for i, eye in enumerate(("left", "right")):
            fx, fy = f.flow[2 * i], f.flow[2 * i + 1]
            bus.put(f"escher/h/vision/{eye}/target", codec.encode(TargetObservation(
                t=f.t, frame=f.frame, eye=eye, seen=f.seen, centroid=(239.5, 239.5) if f.seen else None,
                target_flow=(fx, fy))))
        for joint, value in f.command.items():
            bus.put(f"escher/h/joint/{joint}/command", codec.encode(JointCommand(
                t=f.t, frame=f.frame, joint=joint, kind=f.kind[joint], value=value, mode="adaptive")))


def test_memory_service_categorises_reproduces_and_restores(tmp_path):
    net = MemoryBus()
    plant = net.attach()
    cats: list[Category] = []
    protos: list[Prototype] = []
    plant.subscribe("escher/h/memory/category", lambda k, p: cats.append(codec.decode(p, Category)))
    plant.subscribe("escher/h/memory/prototype/*", lambda k, p: protos.append(codec.decode(p, Prototype)))
    frames, truth = stream(30, seed=0)
    node = Node("memory", "h", net.attach())
    thread = threading.Thread(target=memory_service.run, args=(node, args_for(tmp_path)))
    thread.start()
    try:
        assert wait_for_token(plant, "escher/h/alive/memory", timeout=10)
        publish(plant, frames)
        reply = query_config(plant, "h", "memory")  # answered after the frames queued before it
        assert reply.ok and reply.mode == "full" and reply.params["gestures"] == 30
        late = reply.params["late"]
        assert not query_config(plant, "h", "memory", ConfigRequest(op="set", params={"rows": 3})).ok
        assert query_config(plant, "h", "memory", ConfigRequest(op="set", mode="recall")).mode == "recall"
    finally:
        node.request_stop()
        thread.join(5)
        node.close()
    assert [c.gesture for c in cats] == list(range(30))
    # No controller played them (every command says adaptive), as when a prototype comes
    # late in realtime: each is counted, one per joint (but those stamped after the stream).
    assert late > 0 and late == sum(p.frame <= frames[-1].frame for p in protos)
    assert [c.frame for c in cats] == [end for _, end, _ in truth]
    assert protos and all(p.frame == c.frame + 13 for c in cats if c.reproduce for p in protos
                          if p.class_id == c.class_id and p.t == c.t)
    assert (tmp_path / "memory.npz").is_file()

    second = Node("memory", "h", net.attach())
    thread = threading.Thread(target=memory_service.run, args=(second, args_for(tmp_path, "--mode", "recall")))
    thread.start()
    try:
        assert wait_for_token(plant, "escher/h/alive/memory", timeout=10)
        params = query_config(plant, "h", "memory").params
        assert params["remembered"] == 30 and params["updates"] == 30
    finally:
        second.request_stop()
        thread.join(5)
        second.close()


def test_memory_answers_every_frame_in_order_and_announces_each_gesture_end(tmp_path):
    """The memory as a lockstep participant: one answer per frame, in frame order, blank
    frames answered without any command but the frame that ends a gesture; the answer
    before that frame says so (the plant then waits for its answer early), and its answer
    comes after its category and prototypes."""
    net = MemoryBus()
    plant = net.attach()
    heard: list[tuple[str, object]] = []
    plant.subscribe("escher/h/memory/**", lambda k, p: heard.append((k.rsplit("/", 2)[-2], codec.decode_any(p))))
    frames, truth = stream(12, seed=3)
    node = Node("memory", "h", net.attach())
    thread = threading.Thread(target=memory_service.run, args=(node, args_for(tmp_path, "--state", "none")))
    thread.start()
    try:
        assert wait_for_token(plant, "escher/h/alive/memory", timeout=10)
        assert wait_for_token(plant, "escher/h/lockstep/memory/memory", timeout=10)
        # Commands of blank frames never sent (they need only the observations), but for
        # the frame that ends a gesture (its 4th blank): that one waits for its commands.
        closing = {end + 4 for _, end, _ in truth}
        publish(plant, [f if f.seen or f.frame in closing else FrameSample(f.frame, f.t, False, {}, {}, f.flow)
                        for f in frames])
        reply = query_config(plant, "h", "memory")
        assert reply.ok and reply.params["gestures"] == 12
    finally:
        node.request_stop()
        thread.join(5)
        node.close()
    answers = [m for _, m in heard if isinstance(m, MemoryAnswer)]
    assert [a.frame for a in answers] == [f.frame for f in frames]
    ends = {m.frame for _, m in heard if isinstance(m, Category)}
    detected = {a.frame for a in answers if a.frame - 4 in ends}  # 4 blank frames end a gesture
    assert detected and {a.frame + 1 for a in answers if a.closes_next} == detected
    sent = {a.frame: a.prototypes for a in answers}
    assert sum(sent.values()) == sum(isinstance(m, Prototype) for _, m in heard) > 0
    for i, (_, m) in enumerate(heard):  # each prototype comes before its frame's answer
        if isinstance(m, Prototype):
            answer = next(a for _, a in heard[i:] if isinstance(a, MemoryAnswer))
            assert answer.prototypes > 0 and answer.frame + 13 - 4 == m.frame


def _obs(frame: int, eye: str, seen: bool) -> TargetObservation:
    return TargetObservation(t=frame / 30, frame=frame, eye=eye, seen=seen,
                             centroid=(239.5, 239.5) if seen else None, target_flow=(0.0, 0.0))


def _cmd(frame: int, joint: str) -> JointCommand:
    return JointCommand(t=frame / 30, frame=frame, joint=joint, kind="position", value=0.0, mode="adaptive")


def test_frames_are_handed_over_in_order_blank_ones_without_commands_and_far_parts_aside():
    joints = ("pan", "tilt")
    order = memory_service.InOrder(joints, keep=8, ahead=3)
    handed: list[int] = []

    def add(frame: int, name: str, part: object) -> None:
        handed.extend(p["left"].frame for p in order.add(frame, name, part))  # type: ignore[union-attr]

    for eye in ("left", "right"):
        add(0, eye, _obs(0, eye, True))
    add(1, "left", _obs(1, "left", False))
    add(1, "right", _obs(1, "right", False))
    assert handed == [], "frame 0 was seen: it waits for its commands, and frame 1 for frame 0"
    for j in joints:
        add(0, j, _cmd(0, j))
    assert handed == [0, 1], "a blank frame needs no command"
    order.with_commands = 2
    for eye in ("left", "right"):
        add(2, eye, _obs(2, eye, False))
    assert handed == [0, 1], "unless it may end a gesture"
    for j in joints:
        add(2, j, _cmd(2, j))
    assert handed == [0, 1, 2]
    for far in (10**6, 10**6 + 1, 5):  # forged parts far away never complete: held aside
        add(far + 100, "left", _obs(far + 100, "left", False))
    assert order.next == 3 and order.out_of_window == 3
    # Frame 3 loses a part; once 3 later frames are complete, it is skipped.
    add(3, "left", _obs(3, "left", False))
    for f in (4, 5, 6):
        for eye in ("left", "right"):
            add(f, eye, _obs(f, eye, False))
    assert handed == [0, 1, 2, 4, 5, 6] and order.skipped == 1
    # A restarted plant counts from 0 again: that frame completes aside, the order goes on from it.
    handed.clear()
    order = memory_service.InOrder(joints, keep=8, ahead=3)
    for f in (100, 0):
        for eye in ("left", "right"):
            add(f, eye, _obs(f, eye, False))
    assert handed == [100, 0] and order.restarts == 1
