"""``escher down`` leaves nothing behind: children, grandchildren, the launcher."""

from __future__ import annotations

import os
import signal

from launch_support import StackRun, wait_for

from escher.launch.state import pid_alive

FAMILY = """
services:
  family:
    command: ${PY} ${CHILD} family ${WORK}/pids
    stop_grace_period: 300ms
  other:
    command: sh -c 'sleep 300 & echo $$! > ${WORK}/other; wait'
    depends_on: [family]
    stop_grace_period: 300ms
"""


def _pids(run: StackRun) -> list[int]:
    wait_for(lambda: run.lines("pids") and run.lines("other"), what="the pid files")
    return [*map(int, run.lines("pids")[0].split()), int(run.lines("other")[0])]


def test_down_leaves_no_process_behind(run: StackRun) -> None:
    file = run.write(FAMILY)
    assert run.escher("up", "-d", str(file)).returncode == 0
    launcher = run.launcher_pid(file)
    pids = _pids(run) + [int(r["pid"]) for r in run.ps(file).values()]
    assert all(pid_alive(p) for p in pids)
    down = run.escher("down", str(file))
    assert down.returncode == 0, down.stdout + down.stderr
    assert not pid_alive(launcher)
    assert [p for p in pids if pid_alive(p)] == []  # incl. the SIGTERM-ignoring grandchild
    assert {r["state"] for r in run.ps(file).values()} == {"exited"}


def test_down_cleans_up_after_a_killed_launcher(run: StackRun) -> None:
    file = run.write(FAMILY)
    assert run.escher("up", "-d", str(file)).returncode == 0
    launcher = run.launcher_pid(file)
    pids = _pids(run)
    os.kill(launcher, signal.SIGKILL)
    wait_for(lambda: not pid_alive(launcher), what="the launcher to die")
    assert "not running" in run.escher("ps", str(file)).stderr
    down = run.escher("down", "-p", file.parent.name.lower(),
                      "--timeout", "0.5")
    # -p names the project; the file's folder name is the default project name.
    assert down.returncode == 0, down.stdout + down.stderr
    assert [p for p in pids if pid_alive(p)] == []


def test_second_up_of_a_running_project_is_refused(run: StackRun) -> None:
    file = run.write(FAMILY)
    assert run.escher("up", "-d", str(file)).returncode == 0
    again = run.escher("up", "-d", str(file))
    assert again.returncode == 2 and "is already up" in again.stderr


SETSID = """
services:
  escapee:
    command: sh -c 'setsid sleep 300 & echo $$! > ${WORK}/setsid; wait'
    stop_grace_period: 300ms
"""


def test_down_stops_a_grandchild_that_left_the_group_with_setsid(run: StackRun) -> None:
    file = run.write(SETSID)
    assert run.escher("up", "-d", str(file)).returncode == 0
    wait_for(lambda: run.lines("setsid"), what="the setsid pid file")
    escapee = int(run.lines("setsid")[0])
    service = int(run.ps(file)["escapee"]["pid"])
    assert pid_alive(escapee) and os.getpgid(escapee) != os.getpgid(service)  # it did leave
    down = run.escher("down", str(file))
    assert down.returncode == 0, down.stdout + down.stderr
    assert not pid_alive(escapee)
