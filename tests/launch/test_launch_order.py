"""Start order follows depends_on; ``--exit-code-from`` and ``--abort-on-container-exit``."""

from __future__ import annotations

import signal

from launch_support import StackRun, wait_for

from escher.launch.state import pid_alive

ORDERED = """
name: ordered
services:
  fourth:
    command: ${PY} ${CHILD} record ${WORK}/order fourth
    depends_on:
      third: {condition: service_completed_successfully}
  third:
    command: ${PY} ${CHILD} append ${WORK}/order third
    depends_on:
      second: {condition: service_completed_successfully}
      first: {condition: service_completed_successfully}
  second:
    command: ["${PY}", "${CHILD}", "append", "${WORK}/order", "second"]
    depends_on:
      first: {condition: service_completed_successfully}
  first:
    command: sh -c 'echo first >> ${WORK}/order'
  done:
    command: ${PY} ${CHILD} exit 0
    depends_on:
      fourth: {condition: service_started}
"""


def test_dependency_order_is_honoured(run: StackRun) -> None:
    file = run.write(ORDERED)
    done = run.escher("up", str(file), "--exit-code-from", "done")
    assert done.returncode == 0, done.stdout + done.stderr
    # `done` may finish before `fourth` has written: only the completed chain is ordered.
    assert run.lines("order")[:3] == ["first", "second", "third"]
    rows = run.ps(file)
    assert {n: r["state"] for n, r in rows.items()} == {n: "exited" for n in rows}


def test_up_named_service_starts_only_it_and_its_dependencies(run: StackRun) -> None:
    file = run.write(ORDERED)
    done = run.escher("up", str(file), "second", "--exit-code-from", "second")
    assert done.returncode == 0, done.stdout + done.stderr
    assert run.lines("order") == ["first", "second"]
    assert set(run.ps(file)) == {"first", "second"}


def test_exit_code_from_returns_that_services_code_and_stops_the_rest(run: StackRun) -> None:
    file = run.write("""
name: demo
services:
  server:
    command: ${PY} ${CHILD} family ${WORK}/pids
    stop_grace_period: 300ms
    healthcheck:
      test: ["CMD-SHELL", "test -s ${WORK}/pids"]
      interval: 100ms
  demo:
    command: ${PY} ${CHILD} exit 7
    depends_on:
      server: {condition: service_healthy}
""")
    done = run.escher("up", str(file), "--exit-code-from", "demo")
    assert done.returncode == 7, done.stdout + done.stderr
    assert "demo   | exiting with 7" in done.stdout
    assert run.lines("pids"), done.stdout
    server, grandchild = map(int, run.lines("pids")[0].split())
    assert not pid_alive(server) and not pid_alive(grandchild)


def test_abort_on_container_exit_returns_the_first_exit_code(run: StackRun) -> None:
    file = run.write("""
services:
  sleeper: {command: "${PY} ${CHILD} record ${WORK}/log sleeper"}
  quitter:
    command: ${PY} ${CHILD} exit 4
    depends_on: [sleeper]
""")
    done = run.escher("up", str(file), "--abort-on-container-exit")
    assert done.returncode == 4, done.stdout + done.stderr
    rows = run.ps(file)
    assert rows["sleeper"]["state"] == "exited" and rows["quitter"]["exit_code"] == 4


def test_foreground_up_stops_in_order_on_sigterm(run: StackRun) -> None:
    file = run.write("""
services:
  base: {command: "${PY} ${CHILD} record ${WORK}/log base"}
  top: {command: "${PY} ${CHILD} record ${WORK}/log top", depends_on: [base]}
""")
    proc = run.popen("up", str(file))
    wait_for(lambda: len(run.lines("log")) == 2, what="both services to start")
    proc.send_signal(signal.SIGTERM)
    out, _ = proc.communicate(timeout=20)
    assert proc.returncode == 0, out
    assert run.lines("log")[2:] == ["top stopped", "base stopped"]  # dependents first
    rows = run.ps(file)
    assert all(r["state"] == "exited" for r in rows.values())
