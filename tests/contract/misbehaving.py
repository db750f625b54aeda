"""Services that break their contract in one way each, for the checker's own tests."""

from __future__ import annotations

import argparse
import time
from typing import ClassVar

from pydantic import Field

from escher.node import Node
from escher.params import Params, changed, updated
from escher.schemas.messages import Clock, JointState, MemoryAnswer
from escher.spec import Port, ServiceSpec


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--fault", required=True, choices=["undeclared", "crash", "deaf", "slow_stop",
                                                                  "lax_config", "fixed_settable"])


class MisbehavingParams(Params):
    """What its config declares: ``gain`` settable, ``hidden`` fixed, no modes."""

    settable: ClassVar[tuple[str, ...]] = ("gain",)

    gain: float = Field(0.1, ge=0, le=1)
    hidden: int = 12


PARAMS = MisbehavingParams


def serve_config(node: Node, fault: str) -> None:
    """A config set that breaks its model: ``lax_config`` takes anything, ``fixed_settable``
    lets a fixed parameter change (everything else as :func:`escher.params.changed`)."""
    current = [MisbehavingParams()]

    def set_(mode: str | None, changes: dict) -> None:
        if fault == "lax_config":
            current[0] = current[0].model_copy(update=changes)
        elif mode is None:
            current[0] = updated(current[0], changes, MisbehavingParams.model_fields)
        else:
            current[0] = changed(current[0], mode, changes, "misbehaving")

    node.serve_config(lambda: (None, current[0].model_dump(warnings=False)), set_)


def run(node: Node, args: argparse.Namespace) -> int:
    if args.fault == "deaf":  # subscribes through the raw bus: bad payloads go uncounted
        node.bus.subscribe(node.key("plant/joints"), lambda key, payload: None)
    else:
        node.subscribe("plant/joints", JointState, lambda m: on_state(node, args, m))
    if args.fault in ("lax_config", "fixed_settable"):
        serve_config(node, args.fault)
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
