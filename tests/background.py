"""Long lockstep jobs that a test needs, started when the session starts and run at a low
CPU priority beside the rest of the suite; the test itself is moved to the end of the
session and only waits for its job and checks it.

A lockstep run's results do not depend on how fast it goes, so running it under the
other tests changes nothing it measures; the other tests (realtime ones among them) keep
the CPU they need, because the job runs ``nice``: it takes what they leave idle (the
suite's process-starting tests leave about half of two cores idle). The job has its own
port and head names, as every test does.
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import pytest

NICE = 19  # the lowest: beside a task at 0 it gets about 1.5 % of a contended core


@dataclass
class Job:
    """A command started in a folder of its own; :meth:`wait` returns its outcome."""

    argv: list[str]
    folder: Path = field(default_factory=lambda: Path(tempfile.mkdtemp(prefix="escher-bg-")))
    proc: subprocess.Popen | None = None

    def start(self) -> None:
        # `os.nice` then exec: the job and everything it starts inherit the niceness. It
        # leads a session of its own, so under Linux's autogroup (where niceness counts only
        # within a session's group) its group is niced too, as escher's launcher does for
        # the sessions it starts (escher.launch.process.keep_niceness).
        wrapped = [sys.executable, "-c",
                   f"import os, sys; os.nice({NICE}); from escher.launch.process import keep_niceness; "
                   "keep_niceness(os.getpid()); os.execv(sys.argv[1], sys.argv[1:])", *self.argv]
        with open(self.folder / "out.log", "wb") as out, open(self.folder / "err.log", "wb") as err:
            self.proc = subprocess.Popen(wrapped, cwd=self.folder, stdout=out, stderr=err, start_new_session=True)

    def wait(self, timeout: float) -> tuple[int, str, str]:
        """(return code, stdout, stderr). ``timeout`` counts from this call, the end of the
        rest of the suite: the job may have had almost no CPU until then, and from now on
        it runs alone, as it would have in a test of its own."""
        assert self.proc is not None, "the job was not started"
        try:
            code = self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            self.stop()
            raise
        return code, (self.folder / "out.log").read_text(errors="replace"), \
            (self.folder / "err.log").read_text(errors="replace")

    def stop(self) -> None:
        """SIGTERM (the job stops its own runs), then SIGKILL to what is left."""
        if self.proc is None or self.proc.poll() is not None:
            return
        os.killpg(self.proc.pid, signal.SIGTERM)
        try:
            self.proc.wait(60)
        except subprocess.TimeoutExpired:
            os.killpg(self.proc.pid, signal.SIGKILL)
            self.proc.wait()

    def remove(self) -> None:
        shutil.rmtree(self.folder, ignore_errors=True)


#: node id of a test -> the job it waits for
JOBS: dict[str, Job] = {}


def background(argv: list[str]):
    """Decorator: the test's job is ``argv``, started at the session's start; the test is
    moved to the end and gets it from the ``background_job`` fixture."""

    def mark(test):
        test._background_argv = argv
        return test

    return mark


def collect(items: list[pytest.Item], start: bool = True) -> None:
    """Move each background test to the end of the session and start its job (called
    once the session's tests are chosen: a deselected test starts nothing)."""
    chosen = [item for item in items if getattr(getattr(item, "function", None), "_background_argv", None)]
    for item in chosen:
        items.remove(item)
        items.append(item)
        if start:
            job = Job(list(item.function._background_argv))  # type: ignore[attr-defined]
            JOBS[item.nodeid] = job
            job.start()


def job_of(item: pytest.Item) -> Job:
    """The job of a background test (started now if the session did not start it)."""
    job = JOBS.get(item.nodeid)
    if job is None:
        job = JOBS[item.nodeid] = Job(list(item.function._background_argv))  # type: ignore[attr-defined]
        job.start()
    return job


def finish(passed: set[str]) -> None:
    """Stop every job still running; remove the folders of the tests that passed."""
    for nodeid, job in JOBS.items():
        job.stop()
        if nodeid in passed:
            job.remove()
