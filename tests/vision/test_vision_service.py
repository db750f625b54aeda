"""The vision service's real ``run`` loop on the in-memory bus: answers per eye and frame,
malformed frames dropped and counted while the next good frame works, config get/set."""

from __future__ import annotations

import argparse
import json
import math
import struct
import threading
from collections.abc import Iterator

import pytest

from escher.bus import MemoryBus
from escher.node import Node, query_config
from escher.schemas import codec, keys
from escher.schemas.messages import ConfigRequest, Frame, TargetObservation
from escher.service import identity
from escher.services.vision import service
from escher.services.vision.scenes import Scene, light, rest_joints
from escher.services.vision.spec import SPEC

HEAD = "vt"


class Running:
    """The service in a thread, and a second participant on its in-memory network."""

    def __init__(self, net: MemoryBus, node: Node, thread: threading.Thread, result: list[int]) -> None:
        self.net, self.node, self.thread, self.result = net, node, thread, result
        self.peer = net.attach()
        self.answers: list[TargetObservation] = []
        self.got = threading.Condition()
        self.peer.subscribe(f"escher/{HEAD}/vision/*/target", self._on_answer)

    def _on_answer(self, key: str, payload: bytes) -> None:
        with self.got:
            self.answers.append(codec.decode(payload, TargetObservation))
            self.got.notify_all()

    def send(self, eye: str, payload: bytes) -> None:
        self.peer.put(f"escher/{HEAD}/{keys.camera(eye)}", payload)

    def wait_answers(self, n: int, timeout: float = 10.0) -> list[TargetObservation]:
        with self.got:
            assert self.got.wait_for(lambda: len(self.answers) >= n, timeout), self.answers
            return list(self.answers)


@pytest.fixture
def running() -> Iterator[Running]:
    net = MemoryBus()
    node = Node("vision", HEAD, net)
    parser = argparse.ArgumentParser()
    service.add_arguments(parser)
    args = parser.parse_args(["--set", "threshold=200"])
    result: list[int] = []
    thread = threading.Thread(target=lambda: result.append(service.run(node, args)), daemon=True)
    thread.start()
    r = Running(net, node, thread, result)
    observer = net.attach()
    deadline_ok = threading.Event()
    observer.watch_liveliness(f"escher/{HEAD}/alive/vision", lambda k, alive: alive and deadline_ok.set())
    assert deadline_ok.wait(10.0), "vision did not declare itself ready"
    yield r
    node.request_stop()
    thread.join(5.0)
    assert not thread.is_alive() and result == [0]
    node.close()


def frames(scene: Scene, eye: str, n: int) -> list[Frame]:
    point = scene.point_at(eye, rest_joints(), 1.0, 0.0, distance=20.0)
    return [scene.frame(eye, rest_joints(pan=0.5 * k), [light(point)], t=k / 30, index=k)[0] for k in range(n)]


def envelope(header: dict, data: bytes) -> bytes:
    head = json.dumps(header).encode()
    return codec.MAGIC + struct.pack("<I", len(head)) + head + data


def test_every_frame_of_both_eyes_is_answered_with_its_index_and_time(running: Running, scene: Scene):
    left, right = frames(scene, "left", 3), frames(scene, "right", 3)
    for fl, fr in zip(left, right, strict=True):
        running.send("left", codec.encode(fl))
        running.send("right", codec.encode(fr))
    answers = running.wait_answers(6)
    assert sorted((o.eye, o.frame, o.t) for o in answers) == sorted(
        [("left", f.frame, f.t) for f in left] + [("right", f.frame, f.t) for f in right])
    assert all(o.seen for o in answers)
    last = [o for o in answers if o.frame == 2]
    assert all(o.features > 10 and math.hypot(*o.ego_flow) > 100 for o in last)  # the head pans 15 deg/s


def test_malformed_frames_are_dropped_and_counted_and_the_next_good_frame_works(running: Running, scene: Scene):
    good = frames(scene, "left", 3)
    key = f"escher/{HEAD}/{keys.camera('left')}"
    header = json.loads(good[1].to_json_bytes())
    running.send("left", codec.encode(good[0]))
    running.wait_answers(1)
    running.send("left", b"ESCB\x05")                                       # truncated envelope
    running.send("left", envelope(header, good[1].data[:1000]))             # header and buffer disagree
    running.send("left", envelope(header, b""))                             # empty frame
    small = {**header, "width": 100, "height": 100, "step": 100}
    running.send("left", envelope(small, bytes(100 * 100)))                 # the wrong size
    running.send("left", codec.encode(good[1]))
    running.send("left", codec.encode(good[2]))
    answers = running.wait_answers(3)
    assert [o.frame for o in answers] == [0, 1, 2]
    assert answers[2].features > 10  # flow resumed across the dropped frames
    reply = query_config(running.net.attach(), HEAD, "vision")
    assert reply.dropped[key] == 4  # two refused by decoding, two by the core
    assert reply.received[key] == 5


def test_config_get_and_set(running: Running, scene: Scene):
    peer = running.net.attach()
    reply = query_config(peer, HEAD, "vision")
    assert reply.ok and reply.params["threshold"] == 200 and reply.params["width"] == 480
    reply = query_config(peer, HEAD, "vision", ConfigRequest(op="set", params={"threshold": 256}))
    assert not reply.ok and reply.params["threshold"] == 200
    reply = query_config(peer, HEAD, "vision", ConfigRequest(op="set", params={"min_area": 200}))
    assert reply.ok and reply.params["min_area"] == 200
    running.send("left", codec.encode(frames(scene, "left", 1)[0]))
    assert not running.wait_answers(1)[0].seen  # a pin-point light is far smaller than 200 px


def test_bounded_run_stops_after_n_frames(scene: Scene):
    net = MemoryBus()
    node = Node("vision-left", HEAD, net)
    parser = argparse.ArgumentParser()
    service.add_arguments(parser)
    args = parser.parse_args(["--eye", "left", "--frames", "2"])
    assert identity(SPEC, args) == "vision-left"
    assert identity(SPEC, parser.parse_args([])) == "vision"  # both eyes: one process
    result: list[int] = []
    thread = threading.Thread(target=lambda: result.append(service.run(node, args)), daemon=True)
    thread.start()
    ready = threading.Event()
    net.attach().watch_liveliness(f"escher/{HEAD}/alive/vision-left", lambda k, alive: alive and ready.set())
    assert ready.wait(10.0)
    for f in frames(scene, "left", 2):
        net.attach().put(f"escher/{HEAD}/{keys.camera('left')}", codec.encode(f))
    thread.join(10.0)
    assert result == [0]
    node.close()
