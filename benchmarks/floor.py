"""The lockstep messaging floor: the loop's message pattern with no computation at all.

Stand-ins with the real services' traffic, run on the real node runtime (``Node``,
codec, lockstep barrier), each its own process:

- ``plant``: per frame publishes ``clock``, ``plant/joints`` and two 480 × 480 mono8
  ``Frame`` s (a fixed image), pipelined as the real plant is (frame k goes out once
  the answers through ``needed_before(k)`` are in), waiting for the four joints;
- ``vision``: answers each camera frame with a ``TargetObservation``;
- ``fel``: gathers joint state and its eyes' observations (the real ``FrameGather``)
  and answers with a ``JointCommand``.

So what it measures is the per-frame cost of Zenoh hops, Python callbacks, decoding
and validation, and the spin loops: the floor under everything the services compute.
Run: ``python -m escher.benchmarks.floor ROLE [--joint J] [--frames N]``.
"""

from __future__ import annotations

import argparse
import math
import sys
import time

import numpy as np

from escher.bus import ZenohBus
from escher.lockstep import Barrier, declare_participant
from escher.node import Node, install_signal_handlers
from escher.schemas import keys
from escher.schemas.messages import (
    EYES,
    JOINTS,
    Clock,
    Frame,
    JointCommand,
    JointReading,
    JointState,
    TargetObservation,
)
from escher.zconf import ZenohSettings


def _plant(node: Node, args: argparse.Namespace) -> int:
    period, delay = 1 / 30, 0.05
    clock = node.publisher(keys.CLOCK, Clock)
    joints = node.publisher(keys.JOINTS, JointState)
    cams = {eye: node.publisher(keys.camera(eye), Frame) for eye in EYES}
    barrier = Barrier(node)
    image = np.random.default_rng(0).integers(0, 256, (args.size, args.size), dtype=np.uint8).tobytes()

    def on_command(cmd: JointCommand) -> None:
        barrier.answer(cmd.joint, cmd.frame)

    node.subscribe("joint/*/command", JointCommand, on_command)
    node.ready()
    if not node.spin(lambda: len(barrier.joints) >= 4, timeout=30):
        node.log.error("controllers did not come up")
        return 1
    for k in range(args.frames):
        if node.stopping:
            break
        barrier.wait(math.ceil(k - delay / period - 1e-9) - 1, 1.0)
        barrier.open(k)
        t = k * period
        q = {j: 0.0 for j in JOINTS}
        clock.put(Clock(t=t, frame=k, clock="lockstep", period=period, wall=time.time()))
        joints.put(JointState(t=t, frame=k, joints={j: JointReading(q=0.0, qdot=0.0) for j in JOINTS}))
        for eye in EYES:
            cams[eye].put(Frame(t=t, frame=k, eye=eye, width=args.size, height=args.size, step=args.size,
                                joints=q, data=image))
    barrier.wait(args.frames - 1, 1.0)
    node.log.info("floor plant done: %d frames, %d misses", args.frames, barrier.misses)
    return 0


def _vision(node: Node, args: argparse.Namespace) -> int:
    outs = {eye: node.publisher(keys.target(eye), TargetObservation) for eye in EYES}

    def answer(frame: Frame) -> None:
        outs[frame.eye].put(TargetObservation(t=frame.t, frame=frame.frame, eye=frame.eye, seen=True,
                                              centroid=(240.0, 240.0), error=(0.5, 0.5)))

    for eye in EYES:
        node.subscribe(keys.camera(eye), Frame, answer)
    node.ready()
    node.spin()
    return 0


def _fel(node: Node, args: argparse.Namespace) -> int:
    from escher.services.fel.signals import FrameGather

    gather = FrameGather(args.joint)
    out = node.publisher(keys.command(args.joint), JointCommand)

    def answer(inp) -> None:
        if inp is not None:
            out.put(JointCommand(t=inp.t, frame=inp.frame, joint=args.joint, kind="position", value=inp.q))

    node.subscribe(keys.JOINTS, JointState, lambda m: answer(gather.add_state(m)))
    for eye in gather.eyes:
        node.subscribe(keys.target(eye), TargetObservation, lambda m: answer(gather.add_observation(m)))
    declare_participant(node, args.joint)
    node.ready()
    node.spin()
    return 0


ROLES = {"plant": _plant, "vision": _vision, "fel": _fel}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("role", choices=sorted(ROLES))
    parser.add_argument("--joint", choices=JOINTS, default="pan")
    parser.add_argument("--frames", type=int, default=300)
    parser.add_argument("--size", type=int, default=480, help="image side, px")
    parser.add_argument("--head", default="floor")
    args = parser.parse_args(argv)
    import logging

    logging.basicConfig(level=logging.INFO, stream=sys.stderr,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    name = f"floor-{args.role}" + (f"-{args.joint}" if args.role == "fel" else "")
    node = Node(name, args.head, ZenohBus.open(ZenohSettings.from_env()))
    install_signal_handlers(node)
    try:
        return ROLES[args.role](node, args)
    finally:
        node.close()


if __name__ == "__main__":
    sys.exit(main())
