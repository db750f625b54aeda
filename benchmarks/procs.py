"""Start a stack of escher processes for a benchmark, watch them, and stop them.

Every stack gets its own router port, head names and state directory, so a benchmark
never meets another run on the same machine. Readiness is waited for by liveliness
token, never by a sleep. While the stack runs, a thread samples each process's peak
resident set (``VmHWM`` in ``/proc/<pid>/status``, monotone, so the last sample before
a process exits is its peak to within one sampling period).
"""

from __future__ import annotations

import os
import re
import shutil
import signal
import socket
import subprocess
import tempfile
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Self

from escher.bus import ZenohBus
from escher.launch.harness import escher_argv, free_port  # noqa: F401  (re-exported for the benchmarks)
from escher.zconf import ZenohSettings

JOINTS = ("pan", "tilt", "vergence_left", "vergence_right")


class StackError(RuntimeError):
    """A process of a benchmark stack failed to start or exited early."""


_TICK = os.sysconf("SC_CLK_TCK")


def cpu_seconds(pid: int) -> float | None:
    """User + system CPU time of a live process, s (None once it has gone)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except (OSError, IndexError):
        return None
    return (int(fields[11]) + int(fields[12])) / _TICK


def peak_rss_mb(pid: int) -> float | None:
    """``VmHWM`` of a live process, MB (None once it has gone)."""
    try:
        text = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return None
    m = re.search(r"^VmHWM:\s+(\d+)\s+kB", text, re.MULTILINE)
    return int(m.group(1)) / 1024.0 if m else None


@dataclass
class Proc:
    name: str
    kind: str  # router, plant, vision, fel, floor-…
    popen: subprocess.Popen
    log: Path
    peak_mb: float = 0.0

    def output(self) -> str:
        try:
            return self.log.read_text(errors="replace")
        except OSError:
            return ""


@dataclass
class Stack:
    """A router and the processes started on it; use as a context manager."""

    label: str = "bench"
    extra_env: dict[str, str] = field(default_factory=dict)  # for every process of the stack
    port: int = field(default_factory=free_port)
    procs: list[Proc] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.endpoint = f"tcp/127.0.0.1:{self.port}"
        self.dir = Path(tempfile.mkdtemp(prefix=f"escher-{self.label}-"))
        self._stop = threading.Event()
        self._sampler = threading.Thread(target=self._sample, daemon=True)
        self.bus: ZenohBus | None = None
        self.cpu_log: list[tuple[float, dict[str, float]]] = []  # (wall, name -> CPU s)

    # ---- lifecycle -------------------------------------------------------------
    def __enter__(self) -> Self:
        self._sampler.start()
        return self

    def __exit__(self, exc_type: object, *exc: object) -> None:
        self.close()
        if exc_type is None:  # keep the logs of a failed run for its error message's reader
            shutil.rmtree(self.dir, ignore_errors=True)

    def env(self, head: str) -> dict[str, str]:
        env = dict(os.environ)
        env.update(ESCHER_CONNECT=self.endpoint, ESCHER_HEAD=head, ESCHER_STATE_DIR=str(self.dir / "state"),
                   ESCHER_LOG_LEVEL="INFO")
        env.update(self.extra_env)
        return env

    def start(self, name: str, kind: str, argv: list[str], head: str) -> Proc:
        log = self.dir / f"{name}.log"
        with open(log, "wb") as out:
            popen = subprocess.Popen(argv, env=self.env(head), stdout=out, stderr=subprocess.STDOUT,
                                     start_new_session=True)
        proc = Proc(name, kind, popen, log)
        self.procs.append(proc)
        return proc

    def start_router(self, head: str) -> Proc:
        proc = self.start("router", "router", escher_argv("router", "--listen", self.endpoint, "--head", head), head)
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            if proc.popen.poll() is not None:
                raise StackError(f"router exited with {proc.popen.returncode}: {proc.output()[-2000:]}")
            try:
                with socket.create_connection(("127.0.0.1", self.port), timeout=0.2):
                    break
            except OSError:
                time.sleep(0.02)  # the port is not open yet; the process is alive
        else:
            raise StackError(f"router did not listen on {self.endpoint} within 30 s")
        self.bus = ZenohBus.open(ZenohSettings(connect=[self.endpoint]))
        return proc

    def wait_tokens(self, keys: list[str], timeout: float = 60.0) -> None:
        """Block until every liveliness token in ``keys`` is present; StackError names the missing."""
        assert self.bus is not None
        present: set[str] = set()
        lock = threading.Condition()

        def on_change(key: str, alive: bool) -> None:
            with lock:
                (present.add if alive else present.discard)(key)
                lock.notify_all()

        handle = self.bus.watch_liveliness("escher/**", on_change, history=True)
        try:
            deadline = time.monotonic() + timeout
            with lock:
                while not set(keys) <= present:
                    for p in self.procs:
                        if p.popen.poll() is not None and p.kind != "plant":
                            raise StackError(f"{p.name} exited with {p.popen.returncode}: {p.output()[-2000:]}")
                    left = deadline - time.monotonic()
                    if left <= 0:
                        raise StackError(f"not up within {timeout} s: {sorted(set(keys) - present)}")
                    lock.wait(min(left, 0.5))
        finally:
            handle.undeclare()

    def wait_exit(self, proc: Proc, timeout: float) -> None:
        """Wait for a bounded process (the plant) to finish; StackError if it fails or hangs."""
        try:
            code = proc.popen.wait(timeout)
        except subprocess.TimeoutExpired as exc:
            raise StackError(f"{proc.name} still running after {timeout} s") from exc
        if code != 0:
            raise StackError(f"{proc.name} exited with {code}: {proc.output()[-2000:]}")

    def close(self) -> None:
        """SIGTERM every process still running (children first, the router last), then SIGKILL."""
        self._stop.set()
        for proc in reversed(self.procs):
            if proc.popen.poll() is None:
                try:
                    os.killpg(proc.popen.pid, signal.SIGTERM)
                except ProcessLookupError:
                    pass
                try:
                    proc.popen.wait(5)
                except subprocess.TimeoutExpired:
                    os.killpg(proc.popen.pid, signal.SIGKILL)
                    proc.popen.wait(5)
        if self.bus is not None:
            self.bus.close()
            self.bus = None

    # ---- memory ----------------------------------------------------------------
    def _sample(self) -> None:
        while not self._stop.wait(0.1):
            self.sample_rss()

    def sample_rss(self) -> None:
        cpu = {}
        for proc in list(self.procs):
            mb = peak_rss_mb(proc.popen.pid)
            if mb is not None:
                proc.peak_mb = max(proc.peak_mb, mb)
            c = cpu_seconds(proc.popen.pid)
            if c is not None:
                cpu[proc.name] = c
        self.cpu_log.append((time.time(), cpu))

    def cpu_between(self, start: float, end: float) -> dict[str, float]:
        """CPU seconds each process used between two wall times (nearest samples inside)."""
        inside = [(w, c) for w, c in self.cpu_log if start <= w <= end]
        if len(inside) < 2:
            return {}
        (w0, c0), (w1, c1) = inside[0], inside[-1]
        scale = (end - start) / (w1 - w0)  # stretch the sampled span to the whole interval
        return {n: (c1[n] - c0[n]) * scale for n in c1 if n in c0}

    def peaks(self) -> dict[str, float]:
        self.sample_rss()
        return {p.name: round(p.peak_mb, 1) for p in self.procs}


def start_services(stack: Stack, head: str, *, vision_args: Sequence[str] = (), fel_args: Sequence[str] = (),
                   prefix: str = "") -> list[str]:
    """Start vision and four controllers of ``head``; returns the tokens to wait for."""
    stack.start(f"{prefix}vision", "vision", escher_argv("run", "vision", "--head", head, *vision_args), head)
    for j in JOINTS:
        stack.start(f"{prefix}fel-{j}", "fel",
                    escher_argv("run", "fel", "--joint", j, "--head", head, "--checkpoint-every", "1000",
                                *fel_args), head)
    return [f"escher/{head}/alive/vision"] + [f"escher/{head}/alive/fel-{j}" for j in JOINTS]


def start_plant(stack: Stack, head: str, plant_args: list[str], prefix: str = "") -> Proc:
    return stack.start(f"{prefix}plant", "plant",
                       escher_argv("run", "plant", "--head", head, "--participants", "4", *plant_args), head)


def start_head(stack: Stack, head: str, plant_args: list[str], *, vision_args: Sequence[str] = (),
               fel_args: Sequence[str] = (), prefix: str = "") -> Proc:
    """Vision and four controllers of ``head``, up and ready, then its plant; returns the plant."""
    stack.wait_tokens(start_services(stack, head, vision_args=vision_args, fel_args=fel_args, prefix=prefix))
    return start_plant(stack, head, plant_args, prefix)


_STOPPED = re.compile(r"stopped at frame (\d+): (\d+) misses, (\d+) late, (\d+) stale, (\d+) refused")


def plant_summary(proc: Proc) -> dict[str, int] | None:
    """The plant's own end-of-run counts, from its last log line."""
    m = _STOPPED.search(proc.output())
    if not m:
        return None
    return dict(zip(("frames", "misses", "late", "stale", "refused"), map(int, m.groups()), strict=True))
