"""Shared fixtures: every test gets its own port and head name, so tests never hear
each other, and waits for readiness through liveliness instead of sleeping."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import threading
import time
import uuid
from collections.abc import Iterator
from dataclasses import dataclass

import pytest

from escher.bus import ZenohBus
from escher.zconf import ZenohSettings


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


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


@pytest.fixture
def head() -> str:
    return f"t{uuid.uuid4().hex[:10]}"


@pytest.fixture
def router(head: str) -> Iterator[Router]:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    proc = subprocess.Popen(
        escher_command("router", "--listen", endpoint, "--head", head),
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, start_new_session=True,
    )
    r = Router(endpoint, head, proc)
    wait_for_port(endpoint, proc)
    bus = r.client()
    try:
        assert wait_for_token(bus, f"escher/{head}/alive/router"), "router did not come up"
    finally:
        bus.close()
    yield r
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGTERM)
        try:
            proc.wait(5)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
