"""A reader that subscribes and then never reads: ``python frozen_reader.py ENDPOINT
KEYEXPR TOKEN``. It declares TOKEN once subscribed and prints ``ready``; the test then
stops it with SIGSTOP, so the kernel's socket buffers and the router's queue towards it
fill, as with a hung ``escher echo`` or a client that stops reading its socket. Its link
lease is long (120 s), so the router does not give up on it during a test unless
something waits for it until its block timeout (5 s) runs out."""

from __future__ import annotations

import sys
import threading

from escher.bus import ZenohBus
from escher.zconf import ZenohSettings


def main(endpoint: str, keyexpr: str, token: str) -> None:
    bus = ZenohBus.open(ZenohSettings(connect=[endpoint], extra={"transport/link/tx/lease": 120_000}))
    handles = [bus.subscribe(keyexpr, lambda key, payload: None), bus.token(token)]
    print("ready", flush=True)
    threading.Event().wait()  # until killed
    del handles  # kept until here: a dropped handle undeclares its subscriber or token


if __name__ == "__main__":
    main(*sys.argv[1:4])
