"""Health sources: Zenoh liveliness tokens, progress probes and Compose ``healthcheck.test``
probes.

All report by posting events onto the supervisor's queue; none ever blocks the
supervisor. The escher meaning of "healthy" is "its liveliness token is present": one
liveliness watch per key, with history so a token declared before the watch is seen too.
A token says the process's session is up, not that the service is doing its work (a
process whose loop hangs keeps its token), so a service with a token is also probed for
*progress*: every :data:`PROGRESS_PERIOD` the launcher asks its node how far its loop
has got (:class:`escher.schemas.messages.Progress`, on ``<service>/progress``).
:data:`PROGRESS_MISSES` answers in a row in which its loop did not turn, while its token
was there, make it :class:`Hung`, and the supervisor
kills it so that its restart policy brings it back (process-compose's liveness probe).
Everything goes through the :class:`escher.bus.Bus` seam.
"""

from __future__ import annotations

import subprocess
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path

from escher.bus import Bus, Handle, ZenohBus
from escher.errors import ConfigError, DecodeError
from escher.launch.stack import Healthcheck
from escher.schemas.codec import decode
from escher.schemas.messages import Progress
from escher.zconf import ZenohSettings

PROGRESS_PERIOD = 1.0  # s between progress probes (each waits as long for its answer)
PROGRESS_MISSES = 5  # probes in a row without progress that make a service hung


@dataclass(frozen=True)
class Health:
    """A service became healthy (True) or stopped being healthy (False)."""

    service: str
    healthy: bool
    generation: int = -1  # the process generation a probe ran for; -1: not tied to one


@dataclass(frozen=True)
class HealthSourceFailed:
    """The liveliness watcher could not open its Zenoh session: up cannot wait for health."""

    message: str


@dataclass(frozen=True)
class Hung:
    """A service's loop stopped making progress (its token may still be there)."""

    service: str
    generation: int
    message: str


Post = Callable[[object], None]


def progress_key(liveliness: str) -> str | None:
    """The key a node with the token ``<prefix>/alive/<service>`` answers its progress on
    (``<prefix>/<service>/progress``); None if the token is not of that form."""
    prefix, sep, service = liveliness.rpartition("/alive/")
    if not sep or not prefix or not service or "/" in service or "*" in liveliness:
        return None
    return f"{prefix}/{service}/progress"


class ProgressCheck:
    """Pure core of the progress probe: judges a run of probes.

    A service is judged only once it has answered (a process that is no node, such as the
    router, is left to its token). Then ``misses`` answers in a row with the same loop
    count, each while its token was there, make it hung. A loop that turns starts the
    count again, and so does a probe without an answer or without the token: then the
    launcher cannot tell (the router is away, the link is down, queries do not get
    through) or the service is gone, which its token already says. A probe that gets no
    answer never counts against a service, so nothing that stops queries on their way
    (a frozen reader on the router, say) can make the launcher kill a working one."""

    def __init__(self, misses: int = PROGRESS_MISSES) -> None:
        self.misses = misses
        self.turns: int | None = None  # the loop count last answered
        self.stalled = 0

    def record(self, turns: int | None, token: bool = True) -> bool:
        """Record one probe: ``turns`` answered (None: no answer), ``token`` whether the
        service's token was there. True when the service is (now) hung."""
        if not token or turns is None:
            self.stalled = 0
            return False
        if turns != self.turns:
            self.turns, self.stalled = turns, 0
            return False
        self.stalled += 1
        return self.stalled >= self.misses


class LivelinessWatcher:
    """Watches liveliness keys, and probes progress, through one lazily opened bus (a
    Zenoh client session unless ``open_bus`` says otherwise).

    The session is opened on a background thread the first time a key is watched (by then
    the router service has been started). Zenoh's own connect retry is given a deadline
    (``connect/timeout_ms``), so ``open`` waits for a router that is still starting and
    fails cleanly if it never comes.
    """

    def __init__(self, settings: ZenohSettings, post: Post, open_timeout: float | None,
                 open_bus: Callable[[ZenohSettings], Bus] = ZenohBus.open) -> None:
        retry = {"period_init_ms": 50, "period_max_ms": 500, "period_increase_factor": 1.5}
        wait_ms = -1 if open_timeout is None else int(open_timeout * 1000)  # -1: no limit
        extra = {**settings.extra, "connect/timeout_ms": wait_ms,
                 "connect/retry": retry}
        self._settings = settings.model_copy(update={"mode": "client", "extra": extra})
        self._post = post
        self._open_bus = open_bus
        self._lock = threading.Lock()
        self._keys: dict[str, str] = {}
        self._subscribers: dict[str, Handle] = {}
        self._bus: Bus | None = None
        self._settled = threading.Event()  # the bus is open, or could not be
        self._opener: threading.Thread | None = None
        self._closed = False

    def watch(self, service: str, key: str) -> None:
        """Report ``service``'s health from the presence of a token on ``key``."""
        with self._lock:
            if service in self._keys:
                return
            self._keys[service] = key
            if self._bus is not None:
                self._declare(service, key)
            else:
                self._start_opening()

    def _start_opening(self) -> None:  # with the lock held
        if self._opener is None:
            self._opener = threading.Thread(target=self._open, name="escher-liveliness",
                                            daemon=True)
            self._opener.start()

    def _open(self) -> None:
        try:
            bus = self._open_bus(self._settings)
        except ConfigError as exc:
            self._settled.set()
            self._post(HealthSourceFailed(
                f"cannot watch liveliness: no Zenoh router reachable at "
                f"{', '.join(self._settings.connect_endpoints)} ({exc})"))
            return
        with self._lock:
            if self._closed:
                bus.close()
                self._settled.set()
                return
            self._bus = bus
            for service, key in self._keys.items():
                self._declare(service, key)
        self._settled.set()

    def _declare(self, service: str, key: str) -> None:
        assert self._bus is not None
        post = self._post

        def on_change(_key: str, alive: bool) -> None:  # a transport thread: never block
            post(Health(service, alive))

        self._subscribers[service] = self._bus.watch_liveliness(key, on_change, history=True)

    def probe_progress(self, service: str, generation: int, liveliness: str) -> "ProgressProbe | None":
        """Start probing the progress of one generation of ``service``, whose token is
        ``liveliness`` (None if that is not a node's ``alive/<service>`` token)."""
        key = progress_key(liveliness)
        if key is None:
            return None
        with self._lock:
            if self._bus is None:
                self._start_opening()
        probe = ProgressProbe(service, generation, key, liveliness, self._ready_bus, self._post)
        probe.start()
        return probe

    def _ready_bus(self, stop: threading.Event) -> Bus | None:
        """The open bus, waiting for it (None if it cannot open, or on close or ``stop``)."""
        while not (self._settled.wait(0.1) or stop.is_set()):
            pass
        with self._lock:
            return None if self._closed or stop.is_set() else self._bus

    def close(self) -> None:
        """Undeclare everything and close the session (waits for running callbacks)."""
        with self._lock:
            self._closed = True
            bus, self._bus = self._bus, None
            subscribers, self._subscribers = list(self._subscribers.values()), {}
        for sub in subscribers:
            sub.undeclare()
        if bus is not None:
            bus.close()


class ProgressProbe:
    """Asks one generation of a service how far its loop has got every ``period``; posts
    :class:`Hung` once when :class:`ProgressCheck` says so, then stops."""

    def __init__(self, service: str, generation: int, key: str, liveliness: str,
                 bus: Callable[[threading.Event], Bus | None], post: Post,
                 period: float = PROGRESS_PERIOD, misses: int = PROGRESS_MISSES) -> None:
        self._service, self._generation, self._key = service, generation, key
        self._liveliness = liveliness
        self._bus, self._post = bus, post
        self._period, self._check = period, ProgressCheck(misses)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"escher-progress-{service}",
                                        daemon=True)

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()

    def _run(self) -> None:
        bus = self._bus(self._stop)
        delay = 0.0
        while bus is not None and not self._stop.wait(delay):
            started = time.monotonic()
            try:
                replies = bus.query(self._key, timeout=self._period)
                token = bool(bus.alive(self._liveliness, timeout=self._period))
            except Exception:  # noqa: BLE001 (zenoh's error once the launcher closed the session)
                return
            if self._check.record(_turns(replies), token) and not self._stop.is_set():
                self._post(Hung(self._service, self._generation,
                                f"its loop made no progress for {self._check.stalled} "
                                f"probes of {self._period:g} s ({self._key})"))
                return
            delay = max(0.0, self._period - (time.monotonic() - started))


class CommandProbe:
    """Runs a Compose ``healthcheck.test`` on the host for one process generation.

    The first probe runs at once, then every ``interval`` (``start_interval`` during
    ``start_period``, whose failures do not count). ``retries`` consecutive failures make
    the service unhealthy; any success makes it healthy. Only changes are posted.
    """

    def __init__(self, service: str, generation: int, argv: list[str], check: Healthcheck,
                 env: Mapping[str, str], cwd: Path, post: Post) -> None:
        self._service, self._generation = service, generation
        self._argv, self._check = argv, check
        self._env, self._cwd, self._post = dict(env), cwd, post
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"escher-probe-{service}",
                                        daemon=True)

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()

    def _probe(self) -> bool:
        try:
            done = subprocess.run(self._argv, env=self._env, cwd=self._cwd,
                                  stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                  stderr=subprocess.DEVNULL, timeout=self._check.timeout,
                                  check=False)
        except (OSError, subprocess.TimeoutExpired):
            return False
        return done.returncode == 0

    def _run(self) -> None:
        started = time.monotonic()
        state: bool | None = None
        failures = 0
        delay = 0.0
        while not self._stop.wait(delay):
            ok = self._probe()
            in_start = time.monotonic() - started < self._check.start_period
            if ok:
                failures = 0
            elif not in_start:
                failures += 1
            new = True if ok else (False if failures >= self._check.retries else state)
            if new is not None and new != state and not self._stop.is_set():
                state = new
                self._post(Health(self._service, new, self._generation))
            delay = (self._check.start_interval or self._check.interval) if in_start \
                else self._check.interval


def _turns(replies: list[tuple[str, bytes]]) -> int | None:
    for _key, payload in replies:
        try:
            return decode(payload, Progress).turns
        except DecodeError:
            continue  # not a node's answer
    return None
