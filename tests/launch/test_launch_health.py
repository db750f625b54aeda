"""Health: a service_healthy dependent waits for the liveliness token (or a probe)."""

from __future__ import annotations

from launch_support import StackRun, wait_for

LIVELY = """
name: lively
x-escher:
  connect: ["tcp/127.0.0.1:${ESCHER_PORT}"]
services:
  router:
    command: ${PY} ${CHILD} router ${ESCHER_PORT}
  plant:
    command: ${PY} ${CHILD} token escher/${ESCHER_HEAD}/alive/plant ${WORK}/order ${DELAY:-0.7}
    environment:
      ESCHER_CONNECT: tcp/127.0.0.1:${ESCHER_PORT}
    depends_on: [router]
    x-escher:
      liveliness: escher/${ESCHER_HEAD}/alive/plant
  controller:
    command: ${PY} ${CHILD} record ${WORK}/order controller
    depends_on:
      plant: {condition: service_healthy}
"""


def test_service_healthy_waits_for_the_liveliness_token(run: StackRun) -> None:
    file = run.write(LIVELY)
    up = run.escher("up", "-d", str(file))
    assert up.returncode == 0, up.stdout + up.stderr
    rows = run.ps(file)
    assert rows["plant"]["state"] == "healthy" and rows["plant"]["health"] == "healthy"
    wait_for(lambda: "controller" in run.lines("order"), what="the controller to run")
    # The token child writes "token" just before declaring it; the controller can only
    # have been started after the launcher saw the token.
    assert run.lines("order") == ["token", "controller"]
    logs = run.escher("logs", str(file), "controller", "--no-log-prefix")
    assert logs.stdout == "recorded controller\n"
    down = run.escher("down", str(file))
    assert down.returncode == 0, down.stderr


def test_health_timeout_fails_up_with_a_clear_message(run: StackRun) -> None:
    run.env["DELAY"] = "60"
    file = run.write(LIVELY)
    up = run.escher("up", "-d", "--wait-timeout", "2", str(file))
    assert up.returncode == 1
    assert "service 'plant' did not become healthy in time" in up.stderr
    assert f"escher/{run.head}/alive/plant" in up.stderr
    assert "controller" not in run.lines("order")
    # The failed launcher stops what it started (plant and router take a moment to exit).
    wait_for(lambda: all(r["state"] in ("exited", "created") for r in run.ps(file).values()),
             what="every service stopped after the failed up")
    assert "controller" not in run.lines("order")


def test_command_healthcheck_gates_the_dependent(run: StackRun) -> None:
    file = run.write("""
services:
  slow:
    command: sh -c 'sleep 0.5; echo ready >> ${WORK}/order; touch ${WORK}/ready; exec sleep 60'
    healthcheck:
      test: ["CMD", "test", "-f", "${WORK}/ready"]
      interval: 100ms
  fast:
    command: ${PY} ${CHILD} record ${WORK}/order fast
    depends_on:
      slow: {condition: service_healthy}
""")
    up = run.escher("up", "-d", str(file))
    assert up.returncode == 0, up.stdout + up.stderr
    assert run.ps(file)["slow"]["health"] == "healthy"
    assert run.lines("order")[0] == "ready"
