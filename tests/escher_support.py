"""Test helpers shared across folders: free ports, an embedded router in a process,
and waiting for liveliness tokens (readiness by event, never by a guessed sleep)."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import threading
import time
from dataclasses import dataclass

import pytest

from escher.bus import ZenohBus
from escher.launch.harness import free_port  # noqa: F401  (the tests' one free-port helper)
from escher.zconf import ZenohSettings


def poll_until(condition, timeout: float, what: str, poll: float = 0.05):
    """Poll ``condition`` until it returns something truthy, and return that; fail the
    test on timeout. Only for things with no change event (a state file, a counter)."""
    deadline = time.monotonic() + timeout
    while True:
        value = condition()
        if value:
            return value
        if time.monotonic() > deadline:
            pytest.fail(f"timed out after {timeout} s waiting for {what}")
        time.sleep(poll)


@dataclass
class Router:
    endpoint: str
    head: str
    process: subprocess.Popen

    def env(self, **extra: str) -> dict[str, str]:
        """An environment for child services of this router and head."""
        env = dict(os.environ)
        env.update(ESCHER_CONNECT=self.endpoint, ESCHER_HEAD=self.head, **extra)
        return env

    def client(self) -> ZenohBus:
        return ZenohBus.open(ZenohSettings(connect=[self.endpoint]))


def escher_command(*args: str) -> list[str]:
    return [sys.executable, "-m", "escher.cli", *args]


def wait_for_token(bus: ZenohBus, keyexpr: str, timeout: float = 20.0, alive: bool = True) -> bool:
    """Block until a token matching ``keyexpr`` appears (or, with alive=False, disappears)."""
    event = threading.Event()
    present: set[str] = set()

    def on_change(key: str, is_alive: bool) -> None:
        (present.add if is_alive else present.discard)(key)
        if bool(present) == alive:
            event.set()

    handle = bus.watch_liveliness(keyexpr, on_change, history=True)
    try:
        if not alive and not bus.alive(keyexpr):
            return True
        return event.wait(timeout)
    finally:
        handle.undeclare()


def wait_for_port(endpoint: str, proc: subprocess.Popen, timeout: float = 20.0) -> None:
    """Wait until the router accepts TCP connections; fail at once if it died."""
    host, port = endpoint.split("/", 1)[1].rsplit(":", 1)
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            out = proc.stdout.read().decode(errors="replace") if proc.stdout else ""
            pytest.fail(f"router exited with {proc.returncode}:\n{out}")
        try:
            with socket.create_connection((host, int(port)), timeout=0.2):
                return
        except OSError:
            time.sleep(0.02)  # polling a port that is not open yet; the process is alive
    pytest.fail(f"router did not listen on {endpoint} within {timeout} s")
