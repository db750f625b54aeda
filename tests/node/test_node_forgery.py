"""What a node takes from the bus is a key's own: a put or a token on a wildcard key
expression (which Zenoh delivers to every intersecting subscriber) is nobody's, and a
config reply counts only from the service asked, on the key asked (real Zenoh)."""

from __future__ import annotations

import time

import pytest

from escher.errors import EscherError
from escher.node import Node, query_config
from escher.schemas import codec
from escher.schemas.messages import ConfigReply, JointCommand


def _pan(frame: int) -> bytes:
    return codec.encode(JointCommand(t=0, frame=frame, joint="pan", kind="position", value=0.5))


def test_a_put_on_a_wildcard_key_is_dropped(router):
    sink_bus, src = router.client(), router.client()
    node = Node("plant", router.head, sink_bus)
    got: list[JointCommand] = []
    node.subscribe("joint/*/command", JointCommand, got.append)
    key = node.key("joint/pan/command")
    wild = ["escher/*/joint/pan/command", f"escher/{router.head}/**", "escher/**"]
    try:
        deadline = time.monotonic() + 10
        while not got and time.monotonic() < deadline:  # until the subscription is known
            src.put(key, _pan(0))
            node.spin_once(0.05)
        assert got, "no valid command arrived"
        for expr in wild:
            src.put(expr, _pan(1))
        src.put(key, _pan(2))  # after the wildcards on the same link: heard after them
        assert node.spin(lambda: any(m.frame == 2 for m in got), timeout=10)
        assert {m.frame for m in got} == {0, 2}, "a command on a wildcard key was taken"
        assert all(node.stats.dropped[expr] == 1 for expr in wild), node.stats.dropped
    finally:
        node.close()
        src.close()


def test_a_token_on_a_wildcard_key_is_nobodys(router):
    watcher_bus, src = router.client(), router.client()
    node = Node("plant", router.head, watcher_bus)
    seen: list[str] = []
    node.watch("alive/*", lambda key, alive: seen.append(key) if alive else None)
    own = f"escher/{router.head}/alive/vision"
    tokens = [src.token(f"escher/{router.head}/alive/*"), src.token(f"escher/{router.head}/**"),
              src.token(own)]
    try:
        assert node.spin(lambda: own in seen, timeout=10)
        assert set(seen) - {f"escher/{router.head}/alive/router"} == {own}, seen
    finally:
        for token in tokens:
            token.undeclare()
        node.close()
        src.close()


@pytest.mark.parametrize("forged_key, forged_service", [
    ("escher/{head}/plant/config", "recorder"),  # another service's answer on the key
    ("escher/*/plant/config", "plant"),  # in the plant's name, on a wildcard
])
def test_a_config_reply_counts_only_from_the_service_on_its_key(router, forged_key, forged_service):
    forger, asker = router.client(), router.client()
    reply_key = forged_key.format(head=router.head)
    forged = codec.encode(ConfigReply(ok=True, service=forged_service, mode="forged"))

    def answer(query) -> None:
        try:
            query.reply(reply_key, forged)
        finally:
            query.drop()

    handle = forger.serve(f"escher/{router.head}/**", answer)
    key = f"escher/{router.head}/plant/config"
    try:
        deadline = time.monotonic() + 10
        while not asker.query(key, timeout=0.5) and time.monotonic() < deadline:
            pass  # until the forger's queryable is known: its reply comes
        assert asker.query(key, timeout=2), "the forged reply never came"
        with pytest.raises(EscherError, match="no service answered"):
            query_config(asker, router.head, "plant", timeout=1)
    finally:
        handle.undeclare()
        forger.close()
        asker.close()
