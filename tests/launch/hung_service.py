"""A node that hangs on request, for the progress tests: ``python hung_service.py NAME LOG``.

It appends ``start`` to LOG, serves its config and spins like any escher service. A put
on ``escher/<head>/NAME/hang`` makes its loop block forever while its session, and so
its liveliness token, stay up: a hung process that a token alone calls healthy.
"""

from __future__ import annotations

import os
import sys
import threading

from escher.bus import ZenohBus
from escher.node import Node, install_signal_handlers
from escher.zconf import ZenohSettings


def main(name: str, log: str) -> int:
    with open(log, "a", encoding="utf-8") as fh:
        fh.write("start\n")
    node = Node(name, os.environ["ESCHER_HEAD"], ZenohBus.open(ZenohSettings.from_env()))
    install_signal_handlers(node)

    def refuse(mode, params) -> None:
        raise ValueError("nothing to set")

    node.serve_config(lambda: ("idle", {}), refuse)
    hang = threading.Event()
    node.bus.subscribe(node.key(f"{name}/hang"), lambda key, payload: node.post(hang.wait))
    node.ready()
    try:
        node.spin()
    finally:
        node.close()
    return 0


if __name__ == "__main__":
    sys.exit(main(*sys.argv[1:3]))
