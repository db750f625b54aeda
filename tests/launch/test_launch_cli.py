"""The command line: bad input is one line and exit code 2; ps/logs options."""

from __future__ import annotations

import json

import pytest
from launch_support import StackRun, wait_for


@pytest.mark.parametrize(("text", "message"), [
    ("services:\n  a: {command: x}\nnetwork: {}\n", "unknown top-level key 'network'"),
    ("services:\n  a: {command: x, depends_on: [a]}\n", "cycle: a -> a"),
    ("services: {a: {command: '${X:?set X}'}}\n", "variable X is required: set X"),
    # A service name is its log file's name: it must not climb out of the state folder.
    ("services:\n  ../../../escaped: {command: 'true'}\n", "service name '../../../escaped' is not valid"),
    ("services:\n  /tmp/x: {command: 'true'}\n", "service name '/tmp/x' is not valid"),
])
def test_bad_stack_file_is_one_line_and_exit_2(run: StackRun, text: str, message: str) -> None:
    file = run.write(text)
    done = run.escher("up", str(file))
    assert done.returncode == 2
    assert done.stderr.startswith("escher: error: ") and message in done.stderr
    assert len(done.stderr.strip().splitlines()) == 1 and "Traceback" not in done.stderr


def test_missing_file_and_unknown_exit_code_service(run: StackRun) -> None:
    done = run.escher("up", str(run.root / "absent.yaml"))
    assert done.returncode == 2 and "cannot read stack file" in done.stderr
    file = run.write("services:\n  a: {command: 'true'}\n")
    done = run.escher("up", str(file), "--exit-code-from", "b")
    assert done.returncode == 2 and "--exit-code-from 'b'" in done.stderr
    done = run.escher("logs", "-p", "never-ran")
    assert done.returncode == 2 and "no stack has run" in done.stderr


def test_ps_json_and_logs_tail(run: StackRun) -> None:
    file = run.write("""
name: cli
services:
  talker: {command: "sh -c 'for i in 1 2 3 4; do echo line $$i; done; exec sleep 60'"}
""")
    assert run.escher("up", "-d", str(file)).returncode == 0
    wait_for(lambda: run.escher("logs", "-p", "cli", "talker").stdout.count("\n") == 4,
             what="four log lines")
    assert run.escher("logs", "-p", "cli", "talker", "--tail", "2",
                      "--no-log-prefix").stdout == \
        "line 3\nline 4\n"
    both = run.escher("logs", str(file)).stdout
    assert both.splitlines()[0] == "talker | line 1"
    data = json.loads(run.escher("ps", "-p", "cli", "--json").stdout)
    assert data["project"] == "cli" and data["launcher_running"] is True
    assert data["services"][0]["name"] == "talker" and data["services"][0]["state"] == "running"
