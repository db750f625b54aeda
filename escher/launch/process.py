"""One service's child process: spawn in its own process group, pump output, report exit.

A :class:`Child` is one *generation* of a service (a restart makes a new one). Spawning
is ``subprocess.Popen`` (fork + exec, never a bare fork of this Zenoh-using process) with
``start_new_session=True``, so the child leads its own process group: the launcher stops
the whole group, grandchildren included, and Ctrl-C at the terminal reaches only the
launcher, which then stops the children in order. A descendant that left the group with
``setsid`` is found through its parents and stopped with it; one whose parents have all
exited (a daemon's double fork) is out of reach.
"""

from __future__ import annotations

import errno
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path

from escher.launch.output import LogMux
from escher.launch.state import group_alive, signal_group, stray_groups, wait_groups_gone


def keep_niceness(pid: int) -> None:
    """Give child ``pid``'s scheduling group this process's niceness.

    Where the kernel groups processes by session (Linux's autogroup, on by default on
    desktops and many servers), a child that starts its own session (``setsid``, as
    every escher child does) gets a new group at niceness 0, and a task's own niceness
    counts only within its group: ``nice escher reproduce`` would otherwise compete at
    full weight. Nothing to do at niceness 0 or without autogroup; a refusal (the
    kernel allows one such change every 0.1 s to an unprivileged user) is retried
    briefly, then left."""
    nice = os.getpriority(os.PRIO_PROCESS, 0)
    if nice <= 0:
        return
    path = Path(f"/proc/{pid}/autogroup")
    for _ in range(5):
        try:
            path.write_text(str(nice))
            return
        except BlockingIOError:  # EAGAIN: the kernel's rate limit
            time.sleep(0.11)
        except OSError:  # no autogroup, or the child is gone
            return


@dataclass(frozen=True)
class Exited:
    """A child process ended; ``code`` follows the shell's rule (128 + N for signal N)."""

    service: str
    generation: int
    code: int


def exit_code(returncode: int) -> int:
    """Popen's ``-N`` for "killed by signal N" becomes the shell's ``128 + N``."""
    return 128 - returncode if returncode < 0 else returncode


class Child:
    """A running generation of a service, with its output pump and exit waiter."""

    def __init__(self, service: str, generation: int, argv: list[str], env: Mapping[str, str],
                 cwd: Path, mux: LogMux, post: Callable[[object], None]) -> None:
        self.service, self.generation = service, generation
        self.started = time.monotonic()
        self.done = threading.Event()
        self.code: int | None = None
        self._popen = subprocess.Popen(  # noqa: S603 (argv comes from the user's stack file)
            own_escher(argv), env=dict(env), cwd=cwd, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT, start_new_session=True, close_fds=True)
        self.pid = self._popen.pid  # == its process group id (start_new_session)
        keep_niceness(self.pid)
        assert self._popen.stdout is not None
        self._reader = threading.Thread(target=mux.pump, args=(service, self._popen.stdout),
                                        name=f"escher-out-{service}", daemon=True)
        self._reader.start()
        self._waiter = threading.Thread(target=self._wait, args=(post,),
                                        name=f"escher-wait-{service}", daemon=True)
        self._waiter.start()

    def _wait(self, post: Callable[[object], None]) -> None:
        self.code = exit_code(self._popen.wait())
        self.done.set()
        post(Exited(self.service, self.generation, self.code))

    @property
    def running(self) -> bool:
        return not self.done.is_set()

    def uptime(self) -> float:
        return time.monotonic() - self.started

    def stop(self, sig: int, grace: float, forced: Callable[[], bool] = lambda: False) -> None:
        """Send ``sig`` to the process group; SIGKILL the group if anything is left after
        ``grace`` seconds (or as soon as ``forced()``), then wait for it to empty."""
        strays = stray_groups(self.pid)  # descendants that left the group with setsid
        groups = [self.pid, *strays]
        if self.running or group_alive(self.pid):
            signal_group(self.pid, sig)
        for group in strays:
            signal_group(group, sig)
        deadline = time.monotonic() + grace
        while time.monotonic() < deadline and not forced():
            if self.done.wait(min(0.1, max(0.0, deadline - time.monotonic()))) \
                    and not any(group_alive(g) for g in groups):
                break
        for group in groups:
            if (group == self.pid and self.running) or group_alive(group):
                signal_group(group, signal.SIGKILL)
        self.done.wait(2.0)
        wait_groups_gone(groups, 2.0)

    def join_output(self, timeout: float) -> None:
        """Wait for the output pump to see EOF (the group has closed the pipe)."""
        self._reader.join(timeout)


def own_escher(argv: list[str]) -> list[str]:
    """A command whose program is the bare word ``escher`` runs the launcher's own escher
    (this interpreter, ``python -m escher.cli``), not the first ``escher`` on PATH: with
    two installs (a virtual environment whose bin is not first on PATH, a checkout beside
    a release) the stack would otherwise run another version's services than the
    launcher's, silently. A path (``/opt/x/bin/escher``) is run as written."""
    if argv and argv[0] == "escher":
        return [sys.executable, "-m", "escher.cli", *argv[1:]]
    return argv


def spawn_error(exc: OSError, argv: list[str]) -> str:
    """One line saying why a command could not be started."""
    reason = exc.strerror or str(exc)
    return f"cannot run {argv[0]!r}: {reason}" + (
        "" if os.path.isabs(argv[0]) else " (looked up on PATH)")


def busy_listen_endpoint(argv: list[str]) -> str | None:
    """The first TCP/TLS endpoint an ``escher router --listen EP`` command would listen on
    that something else already listens on (None: all free, or not a router). A router
    that cannot listen exits at once and would be restarted over and over, while the
    launcher, whose session reaches the other router on that port, could take that
    router's token for its own."""
    from escher.spec import process_identity

    if process_identity(argv) != "router":
        return None
    endpoints = [argv[i + 1] for i, word in enumerate(argv[:-1]) if word == "--listen"]
    endpoints += [word.split("=", 1)[1] for word in argv if word.startswith("--listen=")]
    for endpoint in endpoints:
        proto, _, address = endpoint.partition("/")
        host, _, port = address.split("#", 1)[0].rpartition(":")
        if proto not in ("tcp", "tls") or not port.isdigit():
            continue
        try:
            family, kind, _, _, where = socket.getaddrinfo(host.strip("[]"), int(port),
                                                            type=socket.SOCK_STREAM)[0]
        except (OSError, UnicodeError):
            continue  # a name that does not resolve here: the router will say so
        with socket.socket(family, kind) as probe:
            # (SO_REUSEADDR: a port a stopped stack left in TIME_WAIT is free to listen on)
            probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            try:
                probe.bind(where)
            except OSError as exc:
                if exc.errno == errno.EADDRINUSE:
                    return endpoint
    return None
