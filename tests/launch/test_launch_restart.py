"""Restart policies: on-failure comes back with backoff, gives up after max_restarts."""

from __future__ import annotations

from launch_support import StackRun, wait_for

FLAKY = """
services:
  flaky:
    command: ${PY} ${CHILD} flaky ${WORK}/counter ${FAILS}
    restart: ${POLICY:-on-failure}
    x-escher: {backoff_seconds: 0.05, backoff_max_seconds: 0.2, max_restarts: 3}
  steady:
    command: ${PY} ${CHILD} record ${WORK}/log steady
"""


def _state(run: StackRun, file, name: str) -> dict[str, object]:
    return run.ps(file)[name]


def test_crashed_on_failure_service_comes_back(run: StackRun) -> None:
    run.env["FAILS"] = "2"
    file = run.write(FLAKY)
    up = run.escher("up", "-d", str(file))
    assert up.returncode == 0, up.stdout + up.stderr
    row = wait_for(lambda: (r := _state(run, file, "flaky"))["state"] == "running"
                   and r["restarts"] == 2 and r, what="flaky to be running after 2 restarts")
    assert row["pid"] is not None
    logs = run.escher("logs", str(file), "flaky", "--no-log-prefix").stdout.splitlines()
    assert logs == ["run 1: crashing", "run 2: crashing", "run 3: up"]
    table = run.escher("ps", str(file)).stdout.splitlines()
    assert table[0].split() == ["NAME", "STATE", "PID", "RESTARTS", "HEALTH", "UPTIME"]
    assert table[1].split()[:4] == ["flaky", "running", str(row["pid"]), "2"]


def test_service_that_keeps_failing_is_reported_failed(run: StackRun) -> None:
    run.env["FAILS"] = "1000"
    file = run.write(FLAKY)
    up = run.escher("up", "-d", str(file))
    assert up.returncode == 0, up.stdout + up.stderr
    row = wait_for(lambda: (r := _state(run, file, "flaky"))["state"] == "failed" and r,
                   what="flaky to be reported failed")
    assert row["restarts"] == 3 and row["exit_code"] == 3
    assert "after 3 restarts" in str(row["message"])
    assert (run.root / "counter").read_text() == "4"  # first run + 3 restarts, no more
    assert _state(run, file, "steady")["state"] == "running"  # the rest of the stack lives


def test_restart_no_leaves_it_exited(run: StackRun) -> None:
    run.env.update(FAILS="1000", POLICY="no")
    file = run.write(FLAKY)
    up = run.escher("up", "-d", str(file))
    assert up.returncode == 0, up.stdout + up.stderr
    row = wait_for(lambda: (r := _state(run, file, "flaky"))["state"] == "exited" and r,
                   what="flaky to exit")
    assert row["restarts"] == 0 and row["exit_code"] == 3


def test_restart_always_restarts_after_a_clean_exit(run: StackRun) -> None:
    file = run.write("""
services:
  oneshot:
    command: ${PY} ${CHILD} exit 0
    restart: always
    x-escher: {backoff_seconds: 0.05, max_restarts: 2}
  steady:
    command: ${PY} ${CHILD} record ${WORK}/log steady
""")
    up = run.escher("up", "-d", str(file))
    assert up.returncode == 0, up.stdout + up.stderr
    row = wait_for(lambda: (r := _state(run, file, "oneshot"))["state"] == "exited"
                   and r["restarts"] == 2 and r, what="oneshot to be restarted twice")
    assert row["exit_code"] == 0
