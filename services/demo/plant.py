"""A toy lockstep plant for the demo stack: four integrating joints, no physics, no images.

Each frame it publishes the clock and the joint state, waits until every live
lockstep participant (:mod:`escher.lockstep`) has answered that frame (or a wall-clock timeout, counted as a
miss), applies the position commands as rate-limited moves, and steps. After
``--frames`` frames it logs each joint's tracking error and exits, so the demo stack
stops by itself. It exercises the pieces the real plant uses: typed messages,
liveliness, lockstep, config.
"""

from __future__ import annotations

import argparse
import math
import time

from escher.lockstep import Barrier
from escher.node import Node
from escher.schemas import keys
from escher.schemas.messages import JOINTS, Clock, JointCommand, JointReading, JointState


class ToyPlant:
    """Pure core: joints that move toward their commanded positions at a bounded speed."""

    def __init__(self, period: float = 1 / 30, max_speed: float = 3.0) -> None:
        self.period, self.max_speed = period, max_speed
        self.frame = 0
        self.q = {j: 0.0 for j in JOINTS}
        self.qdot = {j: 0.0 for j in JOINTS}
        self.targets: dict[str, float] = {}

    @property
    def t(self) -> float:
        return self.frame * self.period

    def state(self) -> JointState:
        return JointState(
            t=self.t, frame=self.frame,
            joints={j: JointReading(q=self.q[j], qdot=self.qdot[j]) for j in JOINTS},
        )

    def command(self, cmd: JointCommand) -> None:
        if cmd.frame == self.frame and cmd.kind == "position":
            self.targets[cmd.joint] = cmd.value

    def step(self) -> None:
        step = self.max_speed * self.period
        for j in JOINTS:
            goal = self.targets.get(j, self.q[j])
            move = max(-step, min(step, goal - self.q[j]))
            self.qdot[j] = move / self.period
            self.q[j] += move
        self.targets.clear()
        self.frame += 1


def reference(joint: str, t: float) -> float:
    """The demo's reference trajectory for a joint (shared by plant scoring and controllers)."""
    phase = JOINTS.index(joint)
    return 0.3 * math.sin(2 * math.pi * 0.5 * t + phase)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--frames", type=int, default=90, help="frames to run before exiting")
    parser.add_argument("--controllers", type=int, default=4,
                        help="joints whose controllers must be up before the first frame")
    parser.add_argument("--startup-timeout", type=float, default=20.0)
    parser.add_argument("--answer-timeout", type=float, default=1.0,
                        help="wall seconds to wait for a frame's commands before counting a miss")


def run(node: Node, args: argparse.Namespace) -> int:
    plant = ToyPlant()
    barrier = Barrier(node)
    errors = {j: 0.0 for j in JOINTS}

    def on_command(cmd: JointCommand) -> None:
        if barrier.answer(cmd.joint, cmd.frame):
            plant.command(cmd)

    node.subscribe("joint/*/command", JointCommand, on_command)
    clock = node.publisher(keys.CLOCK, Clock)
    joints = node.publisher(keys.JOINTS, JointState)
    def refuse(mode: str | None, params: dict) -> None:
        raise ValueError("the demo plant has no settable parameters")

    node.serve_config(lambda: ("lockstep", {"frame": plant.frame, "misses": barrier.misses}), refuse)
    node.ready()
    if not node.spin(lambda: len(barrier.joints) >= args.controllers, timeout=args.startup_timeout):
        node.log.error("only %d of %d controllers came up", len(barrier.joints), args.controllers)
        return 1
    node.log.info("controllers alive for: %s", ", ".join(sorted(barrier.joints)))
    for _ in range(args.frames):
        barrier.open(plant.frame)
        clock.put(Clock(t=plant.t, frame=plant.frame, clock="lockstep", period=plant.period, wall=time.time()))
        joints.put(plant.state())
        barrier.wait(plant.frame, args.answer_timeout)
        if node.stopping:
            return 0
        plant.step()
        for j in JOINTS:
            errors[j] += (plant.q[j] - reference(j, plant.t)) ** 2
    rms = {j: math.sqrt(errors[j] / args.frames) for j in JOINTS}
    misses = barrier.misses
    node.log.info("ran %d frames, %d missed; tracking RMS (rad): %s", args.frames, misses,
                  ", ".join(f"{j}={v:.4f}" for j, v in rms.items()))
    print(f"demo: {args.frames} frames in lockstep, {misses} missed, "
          f"worst tracking RMS {max(rms.values()):.4f} rad", flush=True)
    return 0 if misses == 0 else 1
