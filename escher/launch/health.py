"""Health sources: Zenoh liveliness tokens and Compose ``healthcheck.test`` probes.

Both report by posting :class:`Health` events onto the supervisor's queue; neither ever
blocks the supervisor. The escher meaning of "healthy" is "its liveliness token is
present": one Zenoh subscriber per watched key, with ``history=True`` so a token declared
before the subscriber is seen too.
"""

from __future__ import annotations

import subprocess
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from escher.errors import ConfigError
from escher.launch.stack import Healthcheck
from escher.zconf import ZenohSettings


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


Post = Callable[[object], None]


class LivelinessWatcher:
    """Watches liveliness keys through one lazily opened Zenoh client session.

    The session is opened on a background thread the first time a key is watched (by then
    the router service has been started). Zenoh's own connect retry is given a deadline
    (``connect/timeout_ms``), so ``open`` waits for a router that is still starting and
    fails cleanly if it never comes.
    """

    def __init__(self, settings: ZenohSettings, post: Post, open_timeout: float | None) -> None:
        retry = {"period_init_ms": 50, "period_max_ms": 500, "period_increase_factor": 1.5}
        wait_ms = -1 if open_timeout is None else int(open_timeout * 1000)  # -1: no limit
        extra = {**settings.extra, "connect/timeout_ms": wait_ms,
                 "connect/retry": retry}
        self._settings = settings.model_copy(update={"mode": "client", "extra": extra})
        self._post = post
        self._lock = threading.Lock()
        self._keys: dict[str, str] = {}
        self._subscribers: dict[str, Any] = {}
        self._session: Any = None
        self._opener: threading.Thread | None = None
        self._closed = False

    def watch(self, service: str, key: str) -> None:
        """Report ``service``'s health from the presence of a token on ``key``."""
        with self._lock:
            if service in self._keys:
                return
            self._keys[service] = key
            if self._session is not None:
                self._declare(service, key)
            elif self._opener is None:
                self._opener = threading.Thread(target=self._open, name="escher-liveliness",
                                                daemon=True)
                self._opener.start()

    def _open(self) -> None:
        try:
            session = self._settings.open()
        except ConfigError as exc:
            self._post(HealthSourceFailed(
                f"cannot watch liveliness: no Zenoh router reachable at "
                f"{', '.join(self._settings.connect_endpoints)} ({exc})"))
            return
        with self._lock:
            if self._closed:
                session.close()
                return
            self._session = session
            for service, key in self._keys.items():
                self._declare(service, key)

    def _declare(self, service: str, key: str) -> None:
        import zenoh

        post = self._post

        def on_sample(sample: Any) -> None:  # runs on a Zenoh thread: never block here
            post(Health(service, sample.kind == zenoh.SampleKind.PUT))

        self._subscribers[service] = self._session.liveliness().declare_subscriber(
            key, on_sample, history=True)

    def close(self) -> None:
        """Undeclare everything and close the session (waits for running callbacks)."""
        with self._lock:
            self._closed = True
            session, self._session = self._session, None
            subscribers, self._subscribers = list(self._subscribers.values()), {}
        for sub in subscribers:
            sub.undeclare()
        if session is not None:
            session.close()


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
