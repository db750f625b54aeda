"""An interrupted ``escher reproduce`` stops everything it started, says so, exits non-zero
and writes no report; a run whose stack was stopped before its end is not counted as done.

The runs' stacks are stand-ins (``reproduce_stand_in.py``) started by the real launcher
through the real ``reproduce`` loop, so these take seconds, not minutes."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import uuid
from pathlib import Path

import pytest
from escher_support import poll_until

pytestmark = pytest.mark.system

STAND_IN = Path(__file__).with_name("reproduce_stand_in.py")


def _ours(ident: str) -> list[int]:
    """Live processes started for this test's stacks (their ESCHER_PROJECT names ``ident``)."""
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            environ = (entry / "environ").read_bytes().split(b"\0")
            state = (entry / "stat").read_text().rsplit(")", 1)[1].split()[0]
        except OSError:
            continue
        if state != "Z" and any(v.startswith(f"ESCHER_PROJECT={ident}".encode()) for v in environ):
            found.append(int(entry.name))
    return found


def _start(tmp_path: Path, runs: int, ignore_sigint: bool = False, jobs: int = 1):
    ident = f"t{uuid.uuid4().hex[:10]}"
    log = tmp_path / "stand-in.log"
    env = {**os.environ, "STAND_IN_LOG": str(log), "STAND_IN_ID": ident}
    env.pop("ESCHER_STATE_DIR", None)

    def as_a_terminal_starts_it() -> None:
        # A shell's job starts with SIGINT and SIGTERM at their defaults and unblocked,
        # whatever the test process has done with them (a disposition of SIG_IGN and a
        # blocked mask are inherited across exec).
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, signal.SIG_DFL)
        signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT, signal.SIGTERM})
        if ignore_sigint:  # as a job started with `&` from a script
            signal.signal(signal.SIGINT, signal.SIG_IGN)

    proc = subprocess.Popen([sys.executable, str(STAND_IN), str(tmp_path / "out"), str(runs), str(jobs)],
                            env=env, cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, start_new_session=True,  # its own group: a terminal's
                            preexec_fn=as_a_terminal_starts_it)
    lines = lambda: log.read_text().splitlines() if log.exists() else []  # noqa: E731
    return proc, ident, lines


def _stop(proc: subprocess.Popen, ident: str) -> None:
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGKILL)
    for pid in _ours(ident):
        os.kill(pid, signal.SIGKILL)


def _what_is_left(tmp_path: Path, ident: str, logged: list[str]) -> str:
    """What a stop that hangs leaves to look at: the stand-ins' log, each live process of
    the test (its command line) and the launchers' logs."""
    parts = [f"stand-in log: {logged}"]
    for pid in [*_ours(ident)]:
        try:
            cmd = (Path("/proc") / str(pid) / "cmdline").read_bytes().replace(b"\0", b" ").decode()
        except OSError:
            continue
        parts.append(f"live {pid}: {cmd}")
    for log in sorted((tmp_path / "out").glob("**/*.log")):
        parts.append(f"--- {log.relative_to(tmp_path)}\n{log.read_text()[-2000:]}")
    return "\n".join(parts)


@pytest.mark.timeout(300)  # (past the 150 s wait below, so that a hang reports what it left)
def test_ctrl_c_during_reproduce_stops_every_process_says_so_and_writes_no_report(tmp_path):
    proc, ident, lines = _start(tmp_path, runs=2)
    try:
        first = poll_until(lambda: any(x.startswith("plant ") for x in lines()) and lines(), 120,
                           "the first run's plant to start")
        run = first[0].split()[1]
        os.killpg(proc.pid, signal.SIGINT)  # Ctrl-C: the terminal signals the foreground group
        try:
            _, err = proc.communicate(timeout=150)  # (longer than the harness's 120 s stop wait)
        except subprocess.TimeoutExpired:
            pytest.fail(f"reproduce did not stop after Ctrl-C:\n{_what_is_left(tmp_path, ident, lines())}")
        assert proc.returncode == 130, err
        assert _ours(ident) == [], f"processes left behind: {lines()}"
        assert f"slow {run} stopped" in lines() and f"plant {run} stopped" in lines(), lines()
        said = [x for x in err.splitlines() if x.startswith("escher reproduce:")]
        assert said and "interrupted" in said[0] and "no report" in said[0], err
        assert "Traceback" not in err, err
        assert not (tmp_path / "out" / "report.md").exists()
        assert not any(x.startswith("plant ") and run not in x for x in lines()), "a second run started"
    finally:
        _stop(proc, ident)


def test_a_run_whose_launcher_is_stopped_is_not_counted_when_reproduce_ignores_sigint(tmp_path):
    """As when `escher reproduce &` from a script (SIGINT ignored) shared its group with the
    launcher and a Ctrl-C reached the launcher alone: the run ends early, with its
    recording; it must not pass for a finished run."""
    proc, ident, lines = _start(tmp_path, runs=1, ignore_sigint=True)
    try:
        first = poll_until(lambda: any(x.startswith("plant ") for x in lines()) and lines(), 120,
                           "the run's plant to start")
        run = first[0].split()[1]
        states = lambda: list((tmp_path / "out").glob("seed0/*/launcher/*/state.json"))  # noqa: E731
        state = json.loads(poll_until(states, 60, "the run's launcher state")[0].read_text())
        os.kill(state["launcher_pid"], signal.SIGINT)
        out, err = proc.communicate(timeout=120)
        assert proc.returncode != 0, (out, err)
        assert not (tmp_path / "out" / "report.md").exists(), "a report was written from a run cut short"
        said = [x for x in err.splitlines() if x.startswith("escher reproduce:")]
        assert said and run in said[0] and "not counted" in said[0], err
        assert "Traceback" not in err, err
        assert _ours(ident) == []
    finally:
        _stop(proc, ident)


@pytest.mark.timeout(300)
def test_ctrl_c_stops_every_run_in_flight_when_runs_go_side_by_side(tmp_path):
    """With --jobs 2 the first and third runs of the plan go together (the second resumes
    the first, so it waits): a Ctrl-C stops both stacks, names both and starts nothing."""
    proc, ident, lines = _start(tmp_path, runs=3, jobs=2)
    try:
        both = lambda: sum(x.startswith("plant ") and x.endswith(" started") for x in lines()) == 2  # noqa: E731
        poll_until(both, 120, "two runs' plants to start")
        running = sorted(x.split()[1] for x in lines() if x.startswith("plant "))
        os.killpg(proc.pid, signal.SIGINT)
        try:
            _, err = proc.communicate(timeout=150)
        except subprocess.TimeoutExpired:
            pytest.fail(f"reproduce did not stop after Ctrl-C:\n{_what_is_left(tmp_path, ident, lines())}")
        assert proc.returncode == 130, err
        assert _ours(ident) == [], f"processes left behind: {lines()}"
        for run in running:
            assert f"slow {run} stopped" in lines() and f"plant {run} stopped" in lines(), lines()
        said = [x for x in err.splitlines() if x.startswith("escher reproduce:")]
        assert said and "interrupted" in said[0] and all(f"seed 0 {run}" in said[0] for run in running), err
        assert "0 of 3 complete" in said[0], err
        assert "Traceback" not in err, err
        assert len({x.split()[1] for x in lines() if x.startswith("plant ")}) == 2, "a third run started"
    finally:
        _stop(proc, ident)
