"""A toy joint controller for the demo stack: follows the demo's reference trajectory.

It answers every joint state with a position command for its joint, one frame ahead
of the reference, and serves a settable ``gain`` through its config queryable.
"""

from __future__ import annotations

import argparse

from escher.lockstep import declare_participant
from escher.node import Node
from escher.schemas import keys
from escher.schemas.messages import JOINTS, JointCommand, JointState
from escher.services.demo.plant import reference


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--joint", required=True, choices=JOINTS)


def run(node: Node, args: argparse.Namespace) -> int:
    params = {"gain": 1.0}
    command = node.publisher(keys.command(args.joint), JointCommand)

    def on_state(state: JointState) -> None:
        q = state.joints[args.joint].q
        goal = reference(args.joint, state.t + 1 / 30)
        value = q + params["gain"] * (goal - q)
        command.put(JointCommand(t=state.t, frame=state.frame, joint=args.joint,
                                 kind="position", value=value, u_fb=value - q, mode="linear"))

    def set_params(mode: str | None, updates: dict) -> None:
        if mode not in (None, "linear"):
            raise ValueError(f"mode {mode!r} not supported; the demo controller is 'linear'")
        unknown = set(updates) - set(params)
        if unknown:
            raise ValueError(f"unknown parameters {sorted(unknown)}; known: {sorted(params)}")
        gain = updates.get("gain", params["gain"])
        if isinstance(gain, bool) or not isinstance(gain, (int, float)) or not 0 < gain <= 1:
            raise ValueError(f"gain must be a number in (0, 1], got {gain!r}")
        params["gain"] = float(gain)

    node.subscribe(keys.JOINTS, JointState, on_state)
    node.serve_config(lambda: ("linear", dict(params)), set_params)
    declare_participant(node, args.joint)
    node.ready()
    node.spin()
    return 0
