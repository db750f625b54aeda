"""The sensorimotor memory as a process: ``memory`` (one per head).

Subscribes to both eyes' target observations and every joint's command; gathers each
frame's parts (:class:`escher.lockstep.FrameAssembler`), feeds the core, publishes a
:class:`Category` per gesture on ``memory/category`` and, when it recognises the
gesture, one :class:`Prototype` per joint on ``memory/prototype/<joint>``.

Lockstep: the memory is not a participant (the plant never waits for it); what it
sends is stamped with the frame from which it applies, ``lead`` frames after the
gesture's last frame, so a run is reproducible as long as the prototype reaches the
controllers within those frames. It checks that it did: the controllers' commands for
the stamped frame must say ``playback``; a prototype that came late is counted
(``late`` in the config) and logged.

The map and the labelled patterns are saved atomically after every learned gesture and
on shutdown, and restored on start (delete the file to start from scratch).
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

from escher.lockstep import FrameAssembler
from escher.node import Node
from escher.schemas import keys
from escher.schemas.messages import EYES, JOINTS, Category, JointCommand, Prototype, TargetObservation

from .core import MODES, MemoryCore, MemoryParams
from .pattern import FrameSample
from .som import SomParams


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--mode", choices=MODES, default="full",
                        help="learn: train only; recall: read-only map, reproduce; full: both")
    parser.add_argument("--joints", nargs="+", choices=JOINTS, default=list(JOINTS),
                        help="joints whose commands make up the pattern (each must have a controller)")
    parser.add_argument("--rows", type=int, default=8)
    parser.add_argument("--cols", type=int, default=8)
    parser.add_argument("--stride", type=int, default=1, help="record every n-th frame (paper: 3 is enough)")
    parser.add_argument("--lead", type=int, default=12, help="frames from a gesture's end to its prototype")
    parser.add_argument("--threshold", type=float, default=0.8, help="membership that triggers reproduction")
    parser.add_argument("--reproduce-after", type=int, default=0, help="gestures learned before reproducing")
    parser.add_argument("--no-flow", action="store_true", help="motor commands only in the pattern")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--state", metavar="FILE",
                        help="map file (default .escher/memory/<head>/memory.npz; 'none' disables)")


def params_from_args(args: argparse.Namespace) -> MemoryParams:
    return MemoryParams(joints=tuple(args.joints), flow=not args.no_flow, stride=args.stride, lead=args.lead,
                        threshold=args.threshold, reproduce_after=args.reproduce_after,
                        som=SomParams(rows=args.rows, cols=args.cols, seed=args.seed))


def state_path(args: argparse.Namespace, head: str) -> Path | None:
    if args.state == "none":
        return None
    if args.state:
        return Path(args.state)
    return Path(os.environ.get("ESCHER_STATE_DIR", ".escher")) / "memory" / head / "memory.npz"


def frame_sample(parts: dict[str, object], joints: tuple[str, ...]) -> FrameSample:
    """One frame's parts (observations by eye, commands by joint) as the core's input."""
    eyes = [parts[e] for e in EYES]
    commands = [parts[j] for j in joints]
    first = eyes[0]
    flow: list[float] = []
    for o in eyes:
        flow.extend(o.target_flow if o.seen else (0.0, 0.0))
    return FrameSample(
        frame=first.frame, t=first.t, seen=any(o.seen for o in eyes),
        command={c.joint: c.value for c in commands}, kind={c.joint: c.kind for c in commands},
        flow=tuple(flow), playback=any(c.mode == "playback" for c in commands),
    )


def run(node: Node, args: argparse.Namespace) -> int:
    core = MemoryCore(params_from_args(args), mode=args.mode)
    path = state_path(args, node.head)
    if path is not None and path.is_file():
        core.restore(path)
        node.log.info("restored %s (%d patterns, %d classes)", path, len(core.motor), len(core.map.classes))
    joints = core.params.joints
    assembler = FrameAssembler((*EYES, *joints), keep=16)
    category = node.publisher(keys.CATEGORY, Category)
    prototype = {j: node.publisher(keys.prototype(j), Prototype) for j in joints}
    expected: dict[int, set[str]] = {}  # stamped frame -> joints whose command must say playback
    late = [0]

    def check(cmd: JointCommand) -> None:
        waiting = expected.get(cmd.frame)
        if waiting is None or cmd.joint not in waiting:
            return
        waiting.discard(cmd.joint)
        if cmd.mode != "playback":
            late[0] += 1
            node.log.warning("prototype for frame %d reached %s late", cmd.frame, cmd.joint)
        if not waiting:
            del expected[cmd.frame]

    def on_part(frame: int, name: str, part: object) -> None:
        if isinstance(part, JointCommand):
            check(part)
        parts = assembler.add(frame, name, part)
        if parts is None:
            return
        answer = core.add(frame_sample(parts, joints))
        if answer is None:
            return
        for proto in answer.prototypes:
            prototype[proto.joint].put(proto)
            expected.setdefault(proto.frame, set()).add(proto.joint)
        category.put(answer.category)
        node.log.info("gesture %d: class %s, membership %.2f, qe %.3f%s", answer.category.gesture,
                      answer.category.class_id, answer.category.membership,
                      answer.category.quantisation_error, ", reproduced" if answer.prototypes else "")
        if path is not None and core.mode != "recall":
            core.save(path)

    def get_config():
        return core.mode, {**core.config(), "late": late[0]}

    def set_config(mode: str | None, params: dict) -> None:
        if mode is not None:
            core._check_mode(mode)
        if params:
            core.update_params(params)
        if mode is not None:
            core.set_mode(mode)

    for eye in EYES:
        node.subscribe(keys.target(eye), TargetObservation, lambda m: on_part(m.frame, m.eye, m))
    for joint in joints:
        node.subscribe(keys.command(joint), JointCommand, lambda m: on_part(m.frame, m.joint, m))
    node.serve_config(get_config, set_config)
    node.ready()
    try:
        node.spin()
    finally:
        if path is not None:
            core.save(path)
            node.log.info("saved %s (%d patterns)", path, len(core.motor))
    return 0
