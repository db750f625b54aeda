"""``escher echo KEY | head``: the reader goes away while messages arrive on the transport's
thread; echo stops (the command then exits quietly) instead of waiting for ever."""

from __future__ import annotations

import io
import threading

from escher.bus import MemoryBus
from escher.inspect import echo


class _GoneReader(io.StringIO):
    def write(self, text: str) -> int:
        raise BrokenPipeError(32, "Broken pipe")


def test_echo_stops_when_its_reader_has_gone():
    bus = MemoryBus()
    raised: list[BaseException] = []

    def listen() -> None:
        try:
            echo(bus, "escher/t/**", count=None, window=600.0, raw=True, out=_GoneReader())
        except BaseException as exc:  # noqa: BLE001 (the test looks at what came out)
            raised.append(exc)

    listener = threading.Thread(target=listen, daemon=True)
    listener.start()
    for _ in range(2000):  # until echo has subscribed and heard one
        bus.put("escher/t/x", b"{}")
        listener.join(0.01)
        if not listener.is_alive():
            break
    assert not listener.is_alive(), "echo kept waiting after its reader had gone"
    assert len(raised) == 1 and isinstance(raised[0], BrokenPipeError)
