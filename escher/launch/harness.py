"""The launcher as a library: start a stack, wait for it, look at it, stop it.

The tests, the benchmarks, the sample script and the experiments all start stacks the
same way, through the launcher's own command line in a child process (the supervisor is
a process of its own by design: it outlives a detached ``up`` and owns the children's
process groups)::

    with harness.up(stack_dict_or_file, folder) as stack:   # escher up -d, healthy
        stack.ps()["plant"]["state"]                        # escher ps --json
        stack.log("plant")
    # escher down on the way out, whatever happened

    code = harness.run(stack_file, exit_code_from="plant", log=path)   # escher up, foreground
    launcher = harness.launch(stack_file, folder, "--host", "robot", log=path,
                              prefix=["ip", "netns", "exec", "robot"])   # ... on a host of its own

:func:`free_port` is the one free-port helper: a stack's router listens on it.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from escher.errors import EscherError
from escher.launch.process import keep_niceness


def free_port() -> int:
    """A TCP port on loopback that nothing listens on right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def escher_argv(*args: str) -> list[str]:
    """The command line of ``escher ARGS`` in this interpreter (no PATH lookup)."""
    return [sys.executable, "-m", "escher.cli", *args]


def write_stack(stack: Mapping[str, Any] | Path, folder: Path, name: str = "stack.yaml") -> Path:
    """A stack file: ``stack`` itself if it is one, else the mapping written into ``folder``."""
    if isinstance(stack, Path):
        return stack.resolve()
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / name
    path.write_text(yaml.safe_dump(dict(stack), sort_keys=False))
    return path.resolve()


@dataclass
class Stack:
    """A stack file and the environment its launcher runs in."""

    file: Path
    env: dict[str, str] = field(default_factory=lambda: dict(os.environ))

    @property
    def folder(self) -> Path:
        return self.file.parent

    def escher(self, *args: str, timeout: float = 60.0) -> subprocess.CompletedProcess[str]:
        """``escher ARGS`` in the stack's folder and environment (never raises on failure)."""
        return subprocess.run(escher_argv(*args), env=self.env, cwd=self.folder, text=True,
                              capture_output=True, timeout=timeout, check=False)

    def up(self, *services: str, timeout: float = 180.0) -> None:
        """``escher up -d``: returns once every service started is healthy (or raises)."""
        done = self.escher("up", "-d", str(self.file), *services, timeout=timeout)
        if done.returncode != 0:
            raise EscherError(f"escher up failed (exit {done.returncode}):\n"
                              + done.stdout[-3000:] + done.stderr[-3000:] + self.logs())

    def down(self, timeout: float = 120.0) -> subprocess.CompletedProcess[str]:
        return self.escher("down", str(self.file), timeout=timeout)

    def ps(self) -> dict[str, dict[str, Any]]:
        """``escher ps --json``: each service's row (state, pid, restarts, ...)."""
        done = self.escher("ps", str(self.file), "--json")
        if done.returncode != 0:
            raise EscherError(f"escher ps failed: {done.stderr.strip()}")
        return {row["name"]: row for row in json.loads(done.stdout)["services"]}

    def log_folder(self) -> Path | None:
        """Where the launcher writes the services' logs (None before any ``up``)."""
        from escher.launch.stack import load_stack

        folder = load_stack(self.file, self.env).state_dir(self.env) / "logs"
        return folder if folder.is_dir() else None

    def log(self, service: str) -> str:
        folder = self.log_folder()
        path = folder / f"{service}.log" if folder else None
        return path.read_text(errors="replace") if path and path.exists() else ""

    def logs(self, lines: int = 15) -> str:
        """The end of every service's log, for a failure message."""
        folder = self.log_folder()
        if folder is None:
            return ""
        return "\n".join(f"--- {p.name}\n" + "\n".join(p.read_text(errors="replace").splitlines()[-lines:])
                         for p in sorted(folder.glob("*.log")))


@contextmanager
def up(stack: Mapping[str, Any] | Path, folder: Path, env: Mapping[str, str] | None = None,
       timeout: float = 180.0) -> Iterator[Stack]:
    """Start ``stack`` (a stack file, or a mapping written to ``folder/stack.yaml``) detached,
    wait until it is healthy, and stop it (``escher down``) on the way out."""
    running = Stack(write_stack(stack, folder), dict(os.environ if env is None else env))
    try:
        running.up(timeout=timeout)
        yield running
    finally:
        running.down()


@dataclass
class Launcher:
    """A foreground launcher (``escher up FILE ...``) running as our child in a session of
    its own, its output in a log file (:func:`launch`)."""

    process: subprocess.Popen[bytes]
    stack: Stack
    log: Path

    def wait(self, timeout: float | None = None) -> int:
        """Its exit code (:class:`subprocess.TimeoutExpired` after ``timeout``)."""
        return self.process.wait(timeout=timeout)

    def stop(self, wait: float = 120.0) -> None:
        """Stop it and its stack (:func:`stop_launcher`); nothing if it has ended."""
        if self.process.poll() is None:
            stop_launcher(self.process, self.stack, wait)

    def output(self) -> str:
        return self.log.read_text(errors="replace") if self.log.exists() else ""


def launch(stack: Mapping[str, Any] | Path, folder: Path, *args: str, log: Path,
           env: Mapping[str, str] | None = None, prefix: Sequence[str] = ()) -> Launcher:
    """Start ``escher up STACK ARGS`` in the foreground of a child (its own session, so a
    Ctrl-C at the terminal reaches the caller alone) and return at once. ``prefix`` runs
    it through another command that execs it (``ip netns exec NS``: a host of its own)."""
    path = write_stack(stack, folder)
    environ = dict(os.environ if env is None else env)
    with open(log, "w") as out:
        process = subprocess.Popen(  # noqa: S603
            [*prefix, *escher_argv("up", str(path), *args)], env=environ,
            cwd=path.parent, stdout=out, stderr=subprocess.STDOUT, start_new_session=True)
    keep_niceness(process.pid)
    return Launcher(process, Stack(path, environ), log)


def run(stack: Mapping[str, Any] | Path, folder: Path, *, exit_code_from: str, log: Path,
        env: Mapping[str, str] | None = None, timeout: float = 1800.0) -> int:
    """Run ``stack`` in the foreground until ``exit_code_from`` exits (``escher up
    --exit-code-from``), with the launcher's output in ``log``; returns its exit code
    (128 + the signal's number if the launcher was stopped by a signal before that).

    Whatever interrupts the wait (KeyboardInterrupt, an exception raised by a signal
    handler, ``timeout``: :class:`subprocess.TimeoutExpired`), the launcher is asked to
    stop its stack and waited for, and the exception goes on. A second Ctrl-C meanwhile
    makes the launcher kill its services at once; a launcher that does not stop is killed,
    and ``escher down`` then stops what it left."""
    launcher = launch(stack, folder, "--exit-code-from", exit_code_from, log=log, env=env)
    with _LIVE_LOCK:
        _LIVE.append(launcher)
    try:
        return launcher.wait(timeout)
    except BaseException:
        launcher.stop()
        raise
    finally:
        with _LIVE_LOCK:
            _LIVE.remove(launcher)


# The foreground launchers :func:`run` is waiting for, in any thread: runs side by side
# each wait in a thread of their own, and only the main thread hears a Ctrl-C.
_LIVE: list[Launcher] = []
_LIVE_LOCK = threading.Lock()


def stop_all(wait: float = 120.0) -> None:
    """Stop every launcher that :func:`run` is waiting for (from any thread), together: each
    is asked to stop its stack (SIGTERM) at once, then all are waited for, as
    :func:`stop_launcher` does for one (a Ctrl-C meanwhile forces them all; one still
    there after ``wait`` s is killed, and ``escher down`` stops what it left). Their
    :func:`run` calls then return the launchers' codes (128 + the signal's number)."""
    with _LIVE_LOCK:
        launchers = [x for x in _LIVE if x.process.poll() is None]
    for launcher in launchers:
        launcher.process.send_signal(signal.SIGTERM)
    deadline = time.monotonic() + wait
    left = list(launchers)
    while left and time.monotonic() < deadline:
        try:
            left[0].process.wait(timeout=max(0.0, min(0.5, deadline - time.monotonic())))
        except KeyboardInterrupt:
            for launcher in left:
                if launcher.process.poll() is None:
                    launcher.process.send_signal(signal.SIGINT)  # a second signal while stopping: forced
        except subprocess.TimeoutExpired:
            pass
        left = [x for x in left if x.process.poll() is None]
    for launcher in left:
        launcher.process.kill()
        launcher.process.wait()
        launcher.stack.down()


def stop_launcher(launcher: subprocess.Popen[bytes], stack: Stack, wait: float = 120.0) -> None:
    """Ask a foreground launcher (our child) to stop its stack (SIGTERM), and wait until it
    has; a Ctrl-C while waiting is passed on (the launcher then kills its services at once).
    If it is still there after ``wait`` s, kill it and let ``escher down`` stop the rest."""
    launcher.send_signal(signal.SIGTERM)
    deadline = time.monotonic() + wait
    while True:
        try:
            launcher.wait(timeout=max(0.0, deadline - time.monotonic()))
            return
        except KeyboardInterrupt:
            launcher.send_signal(signal.SIGINT)  # a second signal while stopping: forced
        except subprocess.TimeoutExpired:
            break
    launcher.kill()
    launcher.wait()
    stack.down()
