"""Two test hosts on one machine: network namespaces joined by a veth pair.

Each namespace has its own interfaces, addresses and ports, so a router listening in one
is reachable from the other only across the veth link, which a test can take down and
bring back. Making namespaces needs root (CAP_NET_ADMIN) and iproute2; where either is
missing, :func:`two_hosts` skips the test and says why.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass

import pytest


def _ip(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(["ip", *args], capture_output=True, text=True, check=False)


def _must(*args: str) -> None:
    done = _ip(*args)
    if done.returncode != 0:
        raise RuntimeError(f"ip {' '.join(args)} failed: {done.stderr.strip()}")


@dataclass(frozen=True)
class Host:
    """One namespace: its name, its address on the link and its end of the veth."""

    netns: str
    address: str
    device: str

    def command(self, argv: list[str]) -> list[str]:
        """``argv`` run inside this host's namespace."""
        return ["ip", "netns", "exec", self.netns, *argv]


@dataclass(frozen=True)
class Link:
    """The veth pair between two hosts."""

    a: Host
    b: Host

    def set(self, up: bool) -> None:
        """Take the link down (both ends) or bring it back."""
        for host in (self.a, self.b):
            _must("-n", host.netns, "link", "set", host.device, "up" if up else "down")


def skip_reason() -> str | None:
    """Why namespaces cannot be made here, or None if they can."""
    if shutil.which("ip") is None:
        return "iproute2's `ip` is not installed"
    if os.geteuid() != 0:
        return "network namespaces need root"
    probe = f"escher-probe-{uuid.uuid4().hex[:6]}"
    done = _ip("netns", "add", probe)
    if done.returncode != 0:
        return f"`ip netns add` refused: {done.stderr.strip()}"
    _ip("netns", "del", probe)
    return None


@contextmanager
def two_hosts(subnet: int | None = None) -> Iterator[Link]:
    """Two namespaces, ``10.<x>.<y>.1`` and ``.2`` on a veth pair; removed afterwards."""
    reason = skip_reason()
    if reason is not None:
        pytest.skip(f"cannot make test hosts: {reason}")
    tag = uuid.uuid4().hex[:6]
    x = subnet if subnet is not None else int(tag[:4], 16)
    prefix = f"10.{100 + x % 100}.{x // 100 % 250}"
    a = Host(f"esc-{tag}-a", f"{prefix}.1", f"ea{tag}")
    b = Host(f"esc-{tag}-b", f"{prefix}.2", f"eb{tag}")
    made: list[str] = []
    try:
        for host in (a, b):
            _must("netns", "add", host.netns)
            made.append(host.netns)
            _must("-n", host.netns, "link", "set", "lo", "up")
        _must("link", "add", a.device, "netns", a.netns, "type", "veth",
              "peer", "name", b.device, "netns", b.netns)
        for host in (a, b):
            _must("-n", host.netns, "addr", "add", f"{host.address}/24", "dev", host.device)
            _must("-n", host.netns, "link", "set", host.device, "up")
        yield Link(a, b)
    finally:
        for name in made:
            # Processes left inside would keep the namespace alive: kill them first.
            pids = _ip("netns", "pids", name).stdout.split()
            for pid in pids:
                try:
                    os.kill(int(pid), 9)
                except (ProcessLookupError, ValueError):
                    pass
            _ip("netns", "del", name)
