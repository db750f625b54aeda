"""A controller of your own, as a joint service: a proportional-derivative law on the
pixel error (docs/EXTENDING.md walks through it).

Register it (no edit to escher) and run it in place of a learning controller:

    ESCHER_SERVICES=pd_controller:SPEC PYTHONPATH=docs/examples escher run pd --joint tilt

It reads what a FEL controller reads (its eyes' target observations and the joint
states), answers every frame with a position command for its own joint (so the plant
waits for it in lockstep), and knows nothing of the lens or the kinematics.
"""

from __future__ import annotations

import argparse

from escher.lockstep import FrameAssembler, declare_participant
from escher.node import Node
from escher.schemas.messages import JOINTS, JointCommand, JointState, TargetObservation
from escher.spec import Port, ServiceSpec

EYES_OF = {"pan": ("left", "right"), "tilt": ("left", "right"),
           "vergence_left": ("left",), "vergence_right": ("right",)}

SPEC = ServiceSpec(
    name="pd",
    module="pd_controller",
    summary="a proportional-derivative law on one joint's pixel error",
    per="joint",
    inputs=(Port("plant/joints", JointState), Port("vision/*/target", TargetObservation)),
    outputs=(Port("joint/{joint}/command", JointCommand),),
    lockstep="joint",
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--joint", required=True, choices=JOINTS)
    parser.add_argument("--kp", type=float, default=1e-3, help="rad per px of error (default 1e-3)")
    parser.add_argument("--kd", type=float, default=3e-4, help="rad per px of error change (default 3e-4)")


def run(node: Node, args: argparse.Namespace) -> int:
    eyes = EYES_OF[args.joint]
    axis = 1 if args.joint == "tilt" else 0  # tilt follows the vertical error, the rest horizontal
    frames = FrameAssembler(("state", *eyes))
    command = node.publisher(f"joint/{args.joint}/command", JointCommand)
    last = [0.0]

    def answer(parts: dict[str, object] | None) -> None:
        if parts is None:
            return
        state = parts["state"]
        assert isinstance(state, JointState)
        seen = [o for e in eyes if isinstance(o := parts[e], TargetObservation) and o.seen]
        q = state.joints[args.joint].q
        error = sum(o.error[axis] for o in seen) / len(seen) if seen else 0.0
        u = -(args.kp * error + args.kd * (error - last[0])) if seen else 0.0
        last[0] = error
        command.put(JointCommand(t=state.t, frame=state.frame, joint=args.joint, kind="position",
                                 value=q + u, u_fb=u, mode="linear"))

    node.subscribe("plant/joints", JointState, lambda m: answer(frames.add(m.frame, "state", m)))
    for eye in eyes:
        node.subscribe(f"vision/{eye}/target", TargetObservation, lambda m: answer(frames.add(m.frame, m.eye, m)))
    declare_participant(node, args.joint)
    node.ready()
    node.spin()
    return 0
