"""A service's real ``run()`` in a thread over the in-memory bus, for throwing payloads at.

The in-memory bus calls a subscriber synchronously from the publisher's thread, so a
payload that fails decoding is counted before :meth:`Running.put` returns, and one the
service refuses is queued before anything put after it. :meth:`Running.barrier` (a
callback posted to the service's own loop) or a config query therefore sees every
payload put before it: counts can be compared exactly, without waiting for time.
"""

from __future__ import annotations

import random
import threading
import time
import traceback
from collections.abc import Callable

from hypothesis import HealthCheck, Phase, settings

from escher.bus import MemoryBus
from escher.node import Node, query_config
from escher.schemas.messages import ConfigReply

#: Hypothesis settings of the service fuzzers: the same examples every run, no example
#: database, no time limit (a 2-core box shared with other work), and no shrinking: the
#: services keep state across examples, so a shrunk replay would not be the same run.
STATEFUL = dict(deadline=None, derandomize=True, database=None, phases=(Phase.explicit, Phase.generate),
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


def fuzz(max_examples: int, **extra: object) -> settings:
    return settings(max_examples=max_examples, **{**STATEFUL, **extra})


class Running:
    """``run(node)`` of one service in a thread, with a peer on the same in-memory network."""

    def __init__(self, service: str, head: str, run: Callable[[Node], object], ready_timeout: float = 60.0) -> None:
        self.service, self.head = service, head
        self.net = MemoryBus()
        self.node = Node(service, head, self.net.attach())
        self.peer = self.net.attach()
        self.result: list[object] = []
        self.crash: list[str] = []

        def target() -> None:
            try:
                self.result.append(run(self.node))
            except BaseException:  # kept for the assertion that names it
                self.crash.append(traceback.format_exc())

        up = threading.Event()
        self.peer.watch_liveliness(self.key(f"alive/{service}"), lambda _k, alive: alive and up.set())
        self.thread = threading.Thread(target=target, name=f"fuzz-{service}", daemon=True)
        self.thread.start()
        if not up.wait(ready_timeout):
            self.check_alive()
            raise AssertionError(f"{service} did not declare itself ready within {ready_timeout} s")

    def key(self, relative: str) -> str:
        return f"escher/{self.head}/{relative}"

    def put(self, relative: str, payload: bytes) -> None:
        self.peer.put(self.key(relative), payload)

    def subscribe(self, relative: str, callback: Callable[[str, bytes], None]) -> None:
        self.peer.subscribe(self.key(relative), callback)

    def check_alive(self) -> None:
        assert not self.crash, f"{self.service} crashed:\n{self.crash[0]}"
        assert self.thread.is_alive(), f"{self.service} returned {self.result} while being fuzzed"
        assert self.peer.alive(self.key(f"alive/{self.service}")), f"{self.service} withdrew its token"

    def _wait(self, event: threading.Event, timeout: float, what: str) -> None:
        deadline = time.monotonic() + timeout
        while not event.wait(0.2):  # not a timing assumption: a dead service fails at once
            self.check_alive()
            assert time.monotonic() < deadline, f"{self.service} did not {what} within {timeout} s"
        self.check_alive()

    def barrier(self, timeout: float = 120.0) -> None:
        """Return once the service's loop has handled everything put so far."""
        self.check_alive()
        done = threading.Event()
        self.node.post(done.set)
        self._wait(done, timeout, "get through its queue")

    def config(self, timeout: float = 120.0) -> ConfigReply:
        """The service's config reply (a barrier too: queries queue behind the payloads)."""
        self.check_alive()
        replies: list[ConfigReply | Exception] = []
        done = threading.Event()

        def ask() -> None:
            try:
                replies.append(query_config(self.peer, self.head, self.service, timeout=timeout))
            except Exception as exc:  # raised in the test's thread below
                replies.append(exc)
            done.set()

        threading.Thread(target=ask, daemon=True).start()
        self._wait(done, timeout, "answer a config query")
        if isinstance(replies[0], Exception):
            raise replies[0]
        return replies[0]

    def stop(self, timeout: float = 60.0) -> object:
        self.node.request_stop()
        self.thread.join(timeout)
        self.node.close()
        assert not self.crash, f"{self.service} crashed:\n{self.crash[0]}"
        assert not self.thread.is_alive(), f"{self.service} did not stop within {timeout} s"
        return self.result[0]


def interleave(rng: random.Random, bad: list[bytes], good: list[bytes]) -> list[bytes]:
    """``bad`` and ``good`` mixed at random, the good ones keeping their order."""
    slots = [True] * len(good) + [False] * len(bad)
    rng.shuffle(slots)
    goods, bads = iter(good), iter(bad)
    return [next(goods) if g else next(bads) for g in slots]
