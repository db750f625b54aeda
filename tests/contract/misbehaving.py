"""Services that break their contract in one way each, for the checker's own tests."""

from __future__ import annotations

import argparse
import time

from escher.node import Node
from escher.schemas.messages import Clock, JointState, MemoryAnswer
from escher.spec import Port, ServiceSpec


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--fault", required=True, choices=["undeclared", "crash", "deaf", "slow_stop"])


def run(node: Node, args: argparse.Namespace) -> int:
    if args.fault == "deaf":  # subscribes through the raw bus: bad payloads go uncounted
        node.bus.subscribe(node.key("plant/joints"), lambda key, payload: None)
    else:
        node.subscribe("plant/joints", JointState, lambda m: on_state(node, args, m))
    node.ready()
    node.spin()
    if args.fault == "slow_stop":
        time.sleep(3.0)
    return 0


def on_state(node: Node, args: argparse.Namespace, message: JointState) -> None:
    if args.fault == "undeclared":
        node.publisher("clock", Clock).put(Clock(t=message.t, frame=message.frame, clock="lockstep",
                                                 period=1 / 30, wall=0.0))
    elif args.fault == "crash":
        raise RuntimeError("a bug in the handler")
    else:
        node.publisher("memory/answer", MemoryAnswer).put(MemoryAnswer(t=message.t, frame=message.frame))


SPEC = ServiceSpec(name="misbehaving", module="misbehaving", summary="breaks its contract on purpose",
                   inputs=(Port("plant/joints", JointState),), outputs=(Port("memory/answer", MemoryAnswer),))
