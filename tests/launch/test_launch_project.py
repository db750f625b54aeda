"""A stack is one project wherever it is started from: its state is found by its name, not
in the working directory; a second start is refused; a router whose port is taken fails at
once; ``ps`` with nothing run is an empty table."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
from pathlib import Path

import pytest
from launch_support import StackRun, wait_for

from escher.launch.state import StatePaths


def _escher(env: dict[str, str], cwd: Path, *args: str, timeout: float = 60.0):
    return subprocess.run([sys.executable, "-m", "escher.cli", *args], env=env, cwd=cwd, text=True,
                          capture_output=True, timeout=timeout, check=False)


def _default_state(run: StackRun) -> dict[str, str]:
    """The launcher's own default state folder, kept inside the test's folder."""
    env = {k: v for k, v in run.env.items() if k != "ESCHER_STATE_DIR"}
    env["XDG_STATE_HOME"] = str(run.root / "xdg")
    return env


def test_the_same_stack_file_from_another_folder_is_the_same_project(run: StackRun) -> None:
    env = _default_state(run)
    (run.root / "stacks").mkdir()
    file = run.write(f"name: p{run.head}\nservices:\n  svc: {{command: \"${{PY}} ${{CHILD}} record "
                     "${WORK}/log svc\"}\n", name="stacks/stack.yaml")
    one, two = run.root / "one", run.root / "two"
    one.mkdir()
    two.mkdir()
    try:
        first = _escher(env, one, "up", "-d", str(file))
        assert first.returncode == 0, first.stderr
        wait_for(lambda: run.lines("log") == ["svc"], what="the service to start")
        again = _escher(env, two, "up", "-d", "../stacks/stack.yaml")
        assert again.returncode == 2 and "is already up" in again.stderr, (again.stdout, again.stderr)
        assert len(again.stderr.strip().splitlines()) == 1
        seen = _escher(env, two, "ps", "../stacks/stack.yaml")
        assert seen.returncode == 0 and "svc" in seen.stdout and "running" in seen.stdout, seen
        by_name = _escher(env, two, "ps", "-p", f"p{run.head}")
        assert by_name.returncode == 0 and "running" in by_name.stdout, by_name
        down = _escher(env, two, "down", str(file))
        assert down.returncode == 0 and "is down" in down.stdout, (down.stdout, down.stderr)
        assert run.lines("log") == ["svc", "svc stopped"]
        assert not (one / ".escher").exists() and not (two / ".escher").exists()
    finally:
        _escher(env, one, "down", str(file))


def test_a_router_whose_port_is_taken_fails_at_once_saying_so(run: StackRun) -> None:
    file = run.write("""
services:
  router: {command: "${PY} -m escher.cli router --listen tcp/127.0.0.1:${ESCHER_PORT} --head ${ESCHER_HEAD}"}
""")
    with socket.socket() as holder:
        holder.bind(("127.0.0.1", run.port))
        holder.listen()
        done = run.escher("up", "-d", "--wait-timeout", "10", str(file), timeout=90)
    assert done.returncode != 0
    assert f"tcp/127.0.0.1:{run.port}" in done.stderr and "already in use" in done.stderr, done.stderr
    assert run.ps(file)["router"]["restarts"] == 0


def test_a_project_has_one_launcher_at_a_time(tmp_path: Path) -> None:
    paths = StatePaths(tmp_path / "p")
    held = paths.lock()
    assert held is not None
    try:
        assert paths.lock() is None, "a second launcher of the project took its lock"
    finally:
        os.close(held)
    again = paths.lock()
    assert again is not None
    os.close(again)


@pytest.mark.parametrize("args", [["ps"], ["ps", "-p", "never-ran"], ["ps", "--json"]])
def test_ps_with_nothing_run_is_an_empty_table(tmp_path: Path, args: list[str]) -> None:
    env = {k: v for k, v in os.environ.items() if k != "ESCHER_STATE_DIR"}
    env["XDG_STATE_HOME"] = str(tmp_path / "xdg")
    done = _escher(env, tmp_path, *args)
    assert done.returncode == 0, done.stderr
    assert done.stderr == ""
    if "--json" in args:
        assert '"services": []' in done.stdout
    else:
        assert done.stdout.split() == ["NAME", "STATE", "PID", "RESTARTS", "HEALTH", "UPTIME"]
