"""The node runtime on the in-memory bus: typed pub/sub, drops, config, liveliness, loop."""

from __future__ import annotations

import threading

import pytest

from escher.bus import MemoryBus, keyexpr_matches
from escher.errors import EscherError
from escher.node import Node, query_config
from escher.schemas import codec
from escher.schemas.messages import ConfigReply, ConfigRequest, JointCommand


def command(frame: int, value: float = 0.1) -> JointCommand:
    return JointCommand(t=frame / 30, frame=frame, joint="pan", kind="position", value=value)


@pytest.mark.parametrize("expr, key, match", [
    ("a/b", "a/b", True), ("a/*", "a/b", True), ("a/*", "a/b/c", False), ("a/**", "a", True),
    ("a/**", "a/b/c", True), ("**/c", "a/b/c", True), ("a/*/c", "a/x/c", True), ("a/b", "a/c", False),
    ("a/fel-$*", "a/fel-pan", True), ("a/fel-$*", "a/vision", False),
])
def test_keyexpr_matching(expr, key, match):
    assert keyexpr_matches(expr, key) is match


def test_malformed_payload_is_counted_and_dropped_while_valid_traffic_continues(caplog):
    net = MemoryBus()
    node = Node("sink", "h", net)
    got = []
    node.subscribe("joint/pan/command", JointCommand, got.append)
    sender = net.attach()
    key = node.key("joint/pan/command")
    sender.put(key, codec.encode(command(0)))
    sender.put(key, b"not json at all")
    sender.put(key, b'{"schema":"escher.JointCommand","version":1,"t":0,"frame":1,"joint":"pan",'
                    b'"kind":"position","value":NaN}')
    sender.put(key, codec.encode(command(2)))
    while node.spin_once(0):
        pass
    assert [m.frame for m in got] == [0, 2]
    assert node.stats.dropped[key] == 2
    assert node.stats.received[key] == 2
    warnings = [r for r in caplog.records if "dropped payload" in r.getMessage()]
    assert len(warnings) == 1  # rate-limited: once per second per key
    assert key in warnings[0].getMessage() and "JSON" in warnings[0].getMessage()


def test_handler_refusal_is_counted_not_fatal():
    net = MemoryBus()
    node = Node("sink", "h", net)

    def handler(msg: JointCommand) -> None:
        if msg.value > 1:
            raise ValueError("out of range")

    node.subscribe("joint/pan/command", JointCommand, handler)
    net.put(node.key("joint/pan/command"), codec.encode(command(0, 5.0)))
    net.put(node.key("joint/pan/command"), codec.encode(command(1, 0.5)))
    while node.spin_once(0):
        pass
    assert node.stats.dropped[node.key("joint/pan/command")] == 1


def test_latest_only_keeps_newest():
    net = MemoryBus()
    node = Node("sink", "h", net)
    got = []
    node.subscribe("joint/pan/command", JointCommand, got.append, latest_only=True)
    for k in range(5):
        net.put(node.key("joint/pan/command"), codec.encode(command(k)))
    while node.spin_once(0):
        pass
    assert [m.frame for m in got] == [4]


def test_publisher_checks_type():
    node = Node("src", "h", MemoryBus())
    pub = node.publisher("joint/pan/command", JointCommand)
    with pytest.raises(TypeError):
        pub.put("hello")  # type: ignore[arg-type]


class _Gain:
    def __init__(self) -> None:
        self.mode, self.gain = "linear", 1e-4

    def get(self):
        return self.mode, {"gain": self.gain}

    def set(self, mode, params):
        if mode not in (None, "linear", "adaptive"):
            raise ValueError(f"unknown mode {mode!r}")
        gain = params.get("gain", self.gain)
        if not 0 < gain < 1:
            raise ValueError("gain must be in (0, 1)")
        self.mode, self.gain = mode or self.mode, gain


def test_config_get_and_set_on_the_spin_thread():
    net = MemoryBus()
    node = Node("fel-pan", "h", net)
    core = _Gain()
    node.serve_config(core.get, core.set)
    spinner = threading.Thread(target=node.spin, daemon=True)
    spinner.start()
    client = net.attach()
    try:
        reply = query_config(client, "h", "fel-pan")
        assert reply.ok and reply.mode == "linear" and reply.params == {"gain": 1e-4}
        reply = query_config(client, "h", "fel-pan", ConfigRequest(op="set", mode="adaptive", params={"gain": 2e-4}))
        assert reply.ok and reply.mode == "adaptive" and core.gain == 2e-4
        reply = query_config(client, "h", "fel-pan", ConfigRequest(op="set", params={"gain": 5.0}))
        assert not reply.ok and "gain" in reply.error and core.gain == 2e-4
        # Sets go to config/set (a key a secure router can refuse): on the get key, refused.
        replies = client.query("escher/h/fel-pan/config", codec.encode(ConfigRequest(op="set", params={"gain": 3e-4})))
        refused = codec.decode(replies[0][1], ConfigReply)
        assert not refused.ok and "escher/h/fel-pan/config/set" in refused.error and core.gain == 2e-4
        # A wildcard query reaches both queryables and is answered once, as a get.
        replies = client.query("escher/h/fel-pan/**", codec.encode(ConfigRequest(op="set", params={"gain": 3e-4})))
        assert [key for key, _ in replies] == ["escher/h/fel-pan/config"] and core.gain == 2e-4
        with pytest.raises(EscherError, match="no service answered"):
            query_config(client, "h", "nobody", timeout=0.2)
    finally:
        node.request_stop()
        spinner.join(2)
    assert not spinner.is_alive()


def test_liveliness_token_appears_with_ready_and_goes_with_close():
    net = MemoryBus()
    watcher = net.attach()
    events = []
    watcher.watch_liveliness("escher/h/alive/**", lambda k, alive: events.append((k, alive)))
    node = Node("vision", "h", net.attach())
    assert watcher.alive("escher/h/alive/**") == []
    node.ready()
    assert watcher.alive("escher/h/alive/**") == ["escher/h/alive/vision"]
    node.close()
    assert events == [("escher/h/alive/vision", True), ("escher/h/alive/vision", False)]


def test_spin_until_and_timeout():
    node = Node("x", "h", MemoryBus())
    hits = []
    node.post(lambda: hits.append(1))
    assert node.spin(lambda: bool(hits), timeout=1.0)
    assert not node.spin(lambda: False, timeout=0.05)
    node.request_stop()
    assert node.spin() is True


def test_bad_names_rejected():
    with pytest.raises(ValueError):
        Node("a/b", "h", MemoryBus())
    with pytest.raises(ValueError):
        Node("x", "**", MemoryBus())


def test_per_key_counts_and_drop_warnings_stay_bounded_under_invented_keys(caplog):
    """A sender that invents keys under a wildcard subscription grows neither the counts,
    the config reply nor the log without bound: past MAX_KEYS keys share one bucket."""
    import time

    from escher.node import MAX_KEYS, MAX_WARNINGS_PER_S, OTHER_KEYS

    net = MemoryBus()
    node = Node("sink", "h", net)
    node.subscribe("joint/*/command", JointCommand, lambda m: None)
    node.subscribe("flood/**", JointCommand, lambda m: None)
    node.serve_config(lambda: (None, {}), lambda mode, params: None)
    sender = net.attach()
    n = 3 * MAX_KEYS
    started = time.monotonic()
    with caplog.at_level("WARNING", logger="escher.sink"):
        sender.put("escher/h/flood/" + "x" * 100_000, b"junk")  # one very long key first
        for i in range(n - 1):
            sender.put(f"escher/h/flood/k{i}", b"junk")
            sender.put(f"escher/h/flood/ok/k{i}", codec.encode(command(i)))
    elapsed = time.monotonic() - started
    while node.spin_once(0):
        pass
    dropped, received = node.stats.dropped, node.stats.received
    assert len(dropped) == MAX_KEYS + 1 and dropped[OTHER_KEYS] == n - MAX_KEYS
    assert sum(dropped.values()) == n and sum(received.values()) == n - 1
    assert len(received) == MAX_KEYS + 1
    warnings = [r for r in caplog.records if "dropped payload" in r.getMessage()]
    assert 1 <= len(warnings) <= MAX_WARNINGS_PER_S * (2 + int(elapsed))
    spinner = threading.Thread(target=node.spin)
    spinner.start()
    try:
        reply = query_config(sender, "h", "sink")
    finally:
        node.request_stop()
        spinner.join(5)
    assert len(reply.dropped) == MAX_KEYS + 1 and len(codec.encode(reply)) < 40_000
