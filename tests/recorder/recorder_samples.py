"""One valid message of every type, and helpers to write them into files."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from escher.schemas import codec
from escher.schemas.base import Message
from escher.schemas.messages import (
    JOINTS,
    MESSAGES,
    Category,
    Clock,
    ConfigReply,
    ConfigRequest,
    EyeTruth,
    FelDiagnostics,
    Frame,
    GroundTruth,
    JointCommand,
    JointReading,
    JointState,
    MemoryAnswer,
    Progress,
    Prototype,
    TargetObservation,
)
from escher.services.recorder.core import Recorder, RecorderSettings

HEAD = "rec"


def frame(eye: str, t: float, index: int, seed: int = 0) -> Frame:
    rng = np.random.default_rng(seed + index)
    pixels = rng.integers(0, 256, size=(48, 64), dtype=np.uint8)
    return Frame(t=t, frame=index, eye=eye, width=64, height=48, step=64,
                 joints={j: 0.01 * i for i, j in enumerate(JOINTS)}, data=pixels.tobytes())


def samples(t: float = 0.5, index: int = 15) -> list[tuple[str, Message]]:
    """(absolute key, message) for every message type."""
    p = f"escher/{HEAD}/"
    reading = JointReading(q=0.1, qdot=-0.2)
    out: list[tuple[str, Message]] = [
        (p + "clock", Clock(t=t, frame=index, clock="lockstep", period=1 / 30, wall=1.7e9)),
        (p + "plant/joints", JointState(t=t, frame=index, joints={j: reading for j in JOINTS})),
        (p + "plant/camera/left", frame("left", t, index)),
        (p + "plant/truth", GroundTruth(t=t, frame=index, present=True, position=(0.1, 0.2, 1.5), label="a",
                                        eyes={"left": EyeTruth(visible=True, horizontal=0.01, vertical=-0.02,
                                                               eccentricity=0.02, distance=1.5, pixel=(240.5, 239.0))},
                                        joints={"pan": 0.1})),
        (p + "vision/left/target", TargetObservation(t=t, frame=index, eye="left", seen=True, centroid=(250.0, 230.0),
                                                     error=(10.0, -10.0), features=12, inlier_ratio=0.5)),
        (p + "joint/pan/command", JointCommand(t=t, frame=index, joint="pan", kind="position", value=0.2, u_fb=0.1)),
        (p + "joint/pan/diagnostics", FelDiagnostics(t=t, frame=index, joint="pan", mode="adaptive", dominance=0.3)),
        (p + "memory/category", Category(t=t, frame=index, gesture=2, winner=(1, 3), membership=0.7,
                                         quantisation_error=0.05)),
        (p + "memory/prototype/pan", Prototype(t=t, frame=index, joint="pan", class_id=1, values=[0.1, 0.2])),
        (p + "memory/answer", MemoryAnswer(t=t, frame=index, prototypes=1, closes_next=True)),
        (p + "recorder/config", ConfigRequest(op="get")),
        (p + "recorder/reply", ConfigReply(ok=True, service="x", params={"a": 1, "b": "c"})),
        (p + "recorder/progress", Progress(service="x", turns=3, handled=2, pending=0)),
    ]
    assert {type(m) for _, m in out} == set(MESSAGES)
    return out


def record(path: Path, items: list[tuple[str, Message | bytes]], **settings) -> Recorder:
    """Record (key, message-or-raw-payload) pairs into ``path`` through the real core."""
    recorder = Recorder(RecorderSettings(output=path, epoch_ns=1_000_000_000_000, **settings))
    for i, (key, item) in enumerate(items):
        payload = item if isinstance(item, bytes) else codec.encode(item)
        recorder.add(key, payload, wall_ns=2_000_000_000_000 + i)
    recorder.close()
    return recorder
