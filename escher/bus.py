"""The transport seam: a small bus interface, with Zenoh and in-memory implementations.

Services never touch the bus directly; :class:`escher.node.Node` does. The in-memory
bus lets a test drive a service's real ``run`` loop without a network, the way an HTTP
client takes a mock transport. Both implementations call callbacks on a thread that is
not the caller's (Zenoh's own threads; the in-memory bus calls synchronously from the
publisher's thread), so callbacks must only hand work over, never block.

Key expressions follow Zenoh: chunks separated by ``/``, ``*`` matches one chunk and
``**`` any number of chunks (including none), and ``$*`` inside a chunk matches any
characters of that chunk (``fel-$*``).

History: a put with ``history=N`` keeps the key's last N samples for late subscribers,
and a subscription with ``history=True`` first receives what such publishers keep, then
the live samples (Zenoh's ``zenoh.ext`` advanced publisher and subscriber; the recorder
uses it to recover what was published while it was down). Plain subscribers see no
difference.
"""

from __future__ import annotations

import logging
import threading
from collections import deque
from dataclasses import dataclass, field
from typing import Any, Callable, Protocol

log = logging.getLogger(__name__)

SampleCallback = Callable[[str, bytes], None]
QueryCallback = Callable[["PendingQuery"], None]
LivelinessCallback = Callable[[str, bool], None]


class Handle(Protocol):
    def undeclare(self) -> None: ...


class PendingQuery(Protocol):
    """A query that must be answered (possibly later, from another thread), then dropped."""

    key: str
    payload: bytes | None

    def reply(self, key: str, payload: bytes) -> None: ...

    def drop(self) -> None: ...


class Bus(Protocol):
    def put(self, key: str, payload: bytes, *, express: bool = False, history: int = 0) -> None: ...

    def subscribe(self, keyexpr: str, callback: SampleCallback, *, history: bool = False) -> Handle: ...

    def serve(self, key: str, callback: QueryCallback) -> Handle: ...

    def query(self, selector: str, payload: bytes | None = None, timeout: float = 2.0) -> list[tuple[str, bytes]]: ...

    def token(self, key: str) -> Handle: ...

    def watch_liveliness(self, keyexpr: str, callback: LivelinessCallback, history: bool = True) -> Handle: ...

    def alive(self, keyexpr: str, timeout: float = 1.0) -> list[str]: ...

    def close(self) -> None: ...


def keyexpr_matches(expr: str, key: str) -> bool:
    """Whether the concrete ``key`` is matched by the key expression ``expr``."""
    return _match(expr.split("/"), key.split("/"))


def _match(pat: list[str], parts: list[str]) -> bool:
    if not pat:
        return not parts
    head, rest = pat[0], pat[1:]
    if head == "**":
        return any(_match(rest, parts[i:]) for i in range(len(parts) + 1))
    if not parts:
        return False
    if head == "*" or head == parts[0]:
        return _match(rest, parts[1:])
    if "$*" in head:  # a chunk with a wildcard inside, e.g. "fel-$*"
        prefix, _, suffix = head.partition("$*")
        chunk = parts[0]
        return chunk.startswith(prefix) and chunk.endswith(suffix) and _match(rest, parts[1:])
    return False


# --------------------------------------------------------------------------- Zenoh


class _ZenohQuery:
    def __init__(self, query: Any) -> None:
        self._query = query
        self.key = str(query.key_expr)
        self.payload = query.payload.to_bytes() if query.payload is not None else None

    def reply(self, key: str, payload: bytes) -> None:
        self._query.reply(key, payload)

    def drop(self) -> None:
        self._query.drop()


class _Undeclare:
    def __init__(self, entity: Any) -> None:
        self._entity = entity

    def undeclare(self) -> None:
        try:
            self._entity.undeclare()
        except Exception as exc:  # the session may already be closed; nothing is lost
            log.debug("undeclare after close: %s", exc)


class ZenohBus:
    """A :class:`Bus` over one Zenoh session (opened by :class:`escher.zconf.ZenohSettings`)."""

    def __init__(self, session: Any) -> None:
        import zenoh

        self._zenoh = zenoh
        self.session = session
        self._publishers: dict[tuple[str, bool, int], Any] = {}
        self._lock = threading.Lock()

    @classmethod
    def open(cls, settings: Any) -> "ZenohBus":
        return cls(settings.open())

    def _publisher(self, key: str, express: bool, history: int = 0) -> Any:
        with self._lock:
            pub = self._publishers.get((key, express, history))
            if pub is None:
                # Never BLOCK: a blocking put waits for the slowest reader of the key, any
                # reader (a frozen `escher echo`, a client that stops reading), and the
                # router waits with it. DROP loses samples only towards a reader whose
                # queue is full; lockstep participants never get that far behind (the
                # plant waits for their answers), see ARCHITECTURE.md, "Congestion".
                pub = self._declare_publisher(key, history, express=express,
                                              congestion_control=self._zenoh.CongestionControl.DROP)
                self._publishers[(key, express, history)] = pub
            return pub

    def _declare_publisher(self, key: str, history: int, **options: Any) -> Any:
        if not history:
            return self.session.declare_publisher(key, **options)
        from zenoh.ext import CacheConfig, MissDetectionConfig, declare_advanced_publisher

        # Sequence numbers (miss detection) order the cache, so no session needs
        # timestamping; publisher detection lets a subscriber that joined first ask later.
        return declare_advanced_publisher(self.session, key, cache=CacheConfig(max_samples=history),
                                          # (zenoh's stub makes its two optional arguments required)
                                          sample_miss_detection=MissDetectionConfig(),  # type: ignore[call-arg]
                                          publisher_detection=True, **options)

    def put(self, key: str, payload: bytes, *, express: bool = False, history: int = 0) -> None:
        self._publisher(key, express, history).put(payload)

    def subscribe(self, keyexpr: str, callback: SampleCallback, *, history: bool = False) -> Handle:
        def on_sample(sample: Any) -> None:
            callback(str(sample.key_expr), sample.payload.to_bytes())

        if not history:
            return _Undeclare(self.session.declare_subscriber(keyexpr, on_sample))
        from zenoh.ext import HistoryConfig, RecoveryConfig, declare_advanced_subscriber

        # Recovery: the first sample after a gap in a publisher's sequence numbers (the
        # router was away: the subscription stays declared, the samples in between are
        # lost) makes it fetch the missing ones from that publisher's cache. History alone
        # fetches only when a publisher is newly detected, which a reconnection may not be
        # (the recorder then missed a realtime outage's frames about one time in three).
        # Zenoh wants a recovery mode named: heartbeat (our publishers send none, so only
        # gaps followed by a sample are recovered).
        return _Undeclare(declare_advanced_subscriber(
            self.session, keyexpr, on_sample, history=HistoryConfig(detect_late_publishers=True),
            recovery=RecoveryConfig(periodic_queries=None, heartbeat=True)))

    def serve(self, key: str, callback: QueryCallback) -> Handle:
        return _Undeclare(self.session.declare_queryable(key, lambda q: callback(_ZenohQuery(q))))

    def query(self, selector: str, payload: bytes | None = None, timeout: float = 2.0) -> list[tuple[str, bytes]]:
        out = []
        for reply in self.session.get(selector, payload=payload, timeout=timeout):
            if reply.ok is not None:
                out.append((str(reply.ok.key_expr), reply.ok.payload.to_bytes()))
        return out

    def token(self, key: str) -> Handle:
        return _Undeclare(self.session.liveliness().declare_token(key))

    def watch_liveliness(self, keyexpr: str, callback: LivelinessCallback, history: bool = True) -> Handle:
        put = self._zenoh.SampleKind.PUT

        def on_sample(sample: Any) -> None:
            callback(str(sample.key_expr), sample.kind == put)

        return _Undeclare(
            self.session.liveliness().declare_subscriber(keyexpr, on_sample, history=history)
        )

    def alive(self, keyexpr: str, timeout: float = 1.0) -> list[str]:
        replies = self.session.liveliness().get(keyexpr, timeout=timeout)
        return sorted(str(r.ok.key_expr) for r in replies if r.ok is not None)

    def close(self) -> None:
        with self._lock:
            for pub in self._publishers.values():
                _Undeclare(pub).undeclare()
            self._publishers.clear()
        self.session.close()

    def __enter__(self) -> "ZenohBus":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# --------------------------------------------------------------------------- memory


@dataclass
class _MemoryQuery:
    key: str
    payload: bytes | None
    replies: list[tuple[str, bytes]] = field(default_factory=list)
    done: threading.Event = field(default_factory=threading.Event)

    def reply(self, key: str, payload: bytes) -> None:
        self.replies.append((key, payload))

    def drop(self) -> None:
        self.done.set()


class _Entry:
    def __init__(self, table: list[Any], item: Any, lock: threading.Lock) -> None:
        self._table, self._item, self._lock = table, item, lock

    def undeclare(self) -> None:
        with self._lock:
            if self._item in self._table:
                self._table.remove(self._item)


class MemoryBus:
    """An in-process :class:`Bus` for tests: same semantics, no network, no threads.

    Several :class:`MemoryBus` objects made with :meth:`attach` share one network, as
    several processes share one Zenoh router. Callbacks run synchronously in the
    publisher's thread, so tests are deterministic.
    """

    def __init__(self, network: "MemoryBus | None" = None) -> None:
        shared = network._net if network is not None else None
        self._net: dict[str, Any] = shared or {"subs": [], "queryables": [], "tokens": [], "watchers": [],
                                               "history": {}, "lock": threading.Lock()}
        self._own: list[Handle] = []
        self.closed = False

    def attach(self) -> "MemoryBus":
        """Another participant on the same in-memory network."""
        return MemoryBus(self)

    def _add(self, table: str, item: Any) -> Handle:
        with self._net["lock"]:
            self._net[table].append(item)
        handle = _Entry(self._net[table], item, self._net["lock"])
        self._own.append(handle)
        return handle

    def _snapshot(self, table: str) -> list[Any]:
        with self._net["lock"]:
            return list(self._net[table])

    def put(self, key: str, payload: bytes, *, express: bool = False, history: int = 0) -> None:
        if history:
            with self._net["lock"]:
                kept = self._net["history"].setdefault(key, deque(maxlen=history))
                kept.append(bytes(payload))
        for expr, callback in self._snapshot("subs"):
            if keyexpr_matches(expr, key):
                callback(key, bytes(payload))

    def subscribe(self, keyexpr: str, callback: SampleCallback, *, history: bool = False) -> Handle:
        if history:
            with self._net["lock"]:
                kept = [(k, p) for k, ps in self._net["history"].items() if keyexpr_matches(keyexpr, k) for p in ps]
            for key, payload in kept:
                callback(key, payload)
        return self._add("subs", (keyexpr, callback))

    def serve(self, key: str, callback: QueryCallback) -> Handle:
        return self._add("queryables", (key, callback))

    def query(self, selector: str, payload: bytes | None = None, timeout: float = 2.0) -> list[tuple[str, bytes]]:
        out: list[tuple[str, bytes]] = []
        for key, callback in self._snapshot("queryables"):
            if keyexpr_matches(selector, key) or keyexpr_matches(key, selector):
                query = _MemoryQuery(selector, payload)  # as Zenoh: the query's own key expression
                callback(query)
                if query.done.wait(timeout):
                    out.extend(query.replies)
        return out

    def token(self, key: str) -> Handle:
        entry = self._add("tokens", key)
        self._notify(key, True)
        net, notify = self._net, self._notify

        class _Token:
            def undeclare(self_inner) -> None:
                with net["lock"]:
                    present = key in net["tokens"]
                entry.undeclare()
                if present:
                    notify(key, False)

        handle = _Token()
        self._own.append(handle)
        return handle

    def _notify(self, key: str, alive: bool) -> None:
        for expr, callback in self._snapshot("watchers"):
            if keyexpr_matches(expr, key):
                callback(key, alive)

    def watch_liveliness(self, keyexpr: str, callback: LivelinessCallback, history: bool = True) -> Handle:
        handle = self._add("watchers", (keyexpr, callback))
        if history:
            for key in self._snapshot("tokens"):
                if keyexpr_matches(keyexpr, key):
                    callback(key, True)
        return handle

    def alive(self, keyexpr: str, timeout: float = 1.0) -> list[str]:
        return sorted(k for k in self._snapshot("tokens") if keyexpr_matches(keyexpr, k))

    def close(self) -> None:
        for handle in reversed(self._own):
            handle.undeclare()
        self._own.clear()
        self.closed = True

    def __enter__(self) -> "MemoryBus":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
