"""A throwaway service, registered by the tests alone: a thermometer on the head that
publishes a message type of its own. It is the worked example of docs/ARCHITECTURE.md
("Adding a service"): one module (its spec, its message and its run) and one
registration, here ``ESCHER_SERVICES=thermometer:SPEC``."""

from __future__ import annotations

import argparse
from typing import Literal

from pydantic import Field

from escher.node import Node
from escher.schemas.base import Message
from escher.schemas.messages import Time
from escher.spec import Port, ServiceSpec


class Temperature(Message):
    """The head's temperature, once per period."""

    SCHEMA = "example.Temperature"
    VERSION = 1

    t: float = Time
    celsius: float = Field(ge=-80.0, le=200.0)
    where: Literal["pan_motor", "tilt_motor"] = "pan_motor"


SPEC = ServiceSpec(
    name="thermometer",
    module="thermometer",
    summary="the head's motor temperature",
    outputs=(Port("sensor/temperature", Temperature),),
    check_args=("--readings", "3"),
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--period", type=float, default=0.05, help="seconds between readings")
    parser.add_argument("--readings", type=int, default=0, help="stop after this many (0: never)")


def run(node: Node, args: argparse.Namespace) -> int:
    out = node.publisher("sensor/temperature", Temperature)
    sent = [0]
    params = {"celsius": 36.5}

    def set_config(mode: str | None, changes: dict) -> None:
        if mode is not None or set(changes) - {"celsius"}:
            raise ValueError("only celsius is settable")
        params.update(changes)

    node.serve_config(lambda: ("reading", dict(params)), set_config)
    node.ready()
    while not node.stopping and (not args.readings or sent[0] < args.readings):
        out.put(Temperature(t=0.05 * sent[0], celsius=params["celsius"]))
        sent[0] += 1
        node.spin(timeout=args.period)
    node.spin()  # a bounded run stays up (answering its config) until it is stopped
    return 0
