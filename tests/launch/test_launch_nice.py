"""A niced launcher (``nice escher up``) runs its services niced, also where the kernel
schedules each session as a group of its own (Linux's autogroup): every escher child
starts a session, and a task's niceness alone counts only within its group."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
from launch_support import StackRun, wait_for

from escher.launch.process import keep_niceness

AUTOGROUP = Path("/proc/self/autogroup")
needs_autogroup = pytest.mark.skipif(not AUTOGROUP.exists(), reason="this kernel has no autogroup")


def _group_nice(pid: int) -> int:
    # "/autogroup-123 nice 7"
    return int(Path(f"/proc/{pid}/autogroup").read_text().split()[-1])


@needs_autogroup
def test_a_child_session_gets_the_parents_niceness():
    script = ("import os, subprocess, sys; os.nice(7); from escher.launch.process import keep_niceness; "
              "p = subprocess.Popen(['sleep', '30'], start_new_session=True); keep_niceness(p.pid); "
              "print(p.pid, flush=True); print(open(f'/proc/{p.pid}/autogroup').read().split()[-1], flush=True); "
              "p.kill(); p.wait()")
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=30, check=True)
    assert done.stdout.split()[1] == "7"


def test_at_niceness_zero_nothing_is_changed():
    if os.getpriority(os.PRIO_PROCESS, 0) != 0:
        pytest.skip("this test runs niced already")
    child = subprocess.Popen(["sleep", "30"], start_new_session=True)
    try:
        before = AUTOGROUP.parent.joinpath(str(child.pid), "autogroup")
        was = before.read_text() if before.exists() else None
        keep_niceness(child.pid)
        assert (before.read_text() if before.exists() else None) == was
    finally:
        child.kill()
        child.wait()


@needs_autogroup
@pytest.mark.system
def test_a_niced_launcher_runs_its_services_niced(run: StackRun) -> None:
    file = run.write("""
services:
  sleeper:
    command: sleep 300
    stop_grace_period: 300ms
""")
    command = run.command("up", "-d", str(file))
    done = subprocess.run(["nice", "-n", "6", *command], env=run.env, cwd=run.root, text=True,
                          capture_output=True, timeout=60)
    try:
        assert done.returncode == 0, done.stdout + done.stderr
        pid = int(wait_for(lambda: run.ps(file)["sleeper"].get("pid"), what="the service's pid"))
        assert os.getpriority(os.PRIO_PROCESS, pid) == 6  # the task's own, inherited
        assert _group_nice(pid) == 6  # and its session's group
    finally:
        run.escher("down", str(file))
