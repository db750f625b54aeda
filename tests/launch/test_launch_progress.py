"""Progress health: a service whose loop hangs keeps its liveliness token, so the token
alone calls it healthy; it also stops answering its config queries, which makes it hung,
and the launcher restarts it."""

from __future__ import annotations

import threading
from pathlib import Path

from launch_support import StackRun, wait_for

from escher.bus import MemoryBus, ZenohBus
from escher.launch.health import Hung, ProgressCheck, ProgressProbe, progress_key
from escher.node import Node, query_config
from escher.zconf import ZenohSettings

HUNG = Path(__file__).with_name("hung_service.py")

STACK = """
name: progress
x-escher:
  connect: ["tcp/127.0.0.1:${ESCHER_PORT}"]
services:
  router:
    command: ${PY} ${CHILD} router ${ESCHER_PORT}
  worker:
    command: ${PY} ${HUNG} worker ${WORK}/starts
    environment:
      ESCHER_CONNECT: tcp/127.0.0.1:${ESCHER_PORT}
    depends_on: [router]
    restart: on-failure
    x-escher:
      liveliness: escher/${ESCHER_HEAD}/alive/worker
      backoff_seconds: 0.1
"""


def test_progress_key_is_where_the_node_answers():
    assert progress_key("escher/h/alive/fel-pan") == "escher/h/fel-pan/progress"
    assert progress_key("escher/h/alive/*") is None
    assert progress_key("some/token") is None


def test_progress_check_judges_only_a_node_whose_loop_stopped_with_its_token_there():
    check = ProgressCheck(misses=3)
    assert not any(check.record(None) for _ in range(10)), "never answered: not judged"
    assert not check.record(5)
    assert not check.record(5) and not check.record(5), "two probes without progress"
    assert not check.record(5, token=False), "unreachable: no verdict, and the count restarts"
    assert not check.record(5) and not check.record(5)
    assert not check.record(None), "no answer: no verdict either, and the count restarts"
    assert not check.record(5) and not check.record(5)
    assert check.record(5)
    busy = ProgressCheck(misses=3)
    assert not any(busy.record(n) for n in range(100)), "a loop that turns is never hung"


def test_a_node_whose_loop_hangs_is_reported_hung_once():
    net = MemoryBus()
    node = Node("worker", "h", net.attach())
    node.serve_config(lambda: ("idle", {}), lambda mode, params: None)
    node.ready()
    spin = threading.Thread(target=node.spin, daemon=True)
    spin.start()
    events: list[object] = []
    launcher = net.attach()
    probe = ProgressProbe("worker", 1, "escher/h/worker/progress", "escher/h/alive/worker",
                          lambda stop: launcher, events.append, period=0.05, misses=3)
    probe.start()
    hang = threading.Event()
    try:
        assert query_config(launcher, "h", "worker").ok
        wait_for(lambda: probe._check.turns is not None, what="a first answer")
        assert events == []
        node.post(hang.wait)  # the loop blocks; the token stays
        wait_for(lambda: events, what="the hung report")
    finally:
        probe.stop()
        hang.set()
        node.request_stop()
        spin.join(5)
    assert len(events) == 1 and isinstance(events[0], Hung)
    assert events[0].service == "worker" and events[0].generation == 1


def test_the_launcher_restarts_a_service_that_hangs_with_its_token(run: StackRun) -> None:
    run.env["HUNG"] = str(HUNG)
    file = run.write(STACK)
    up = run.escher("up", "-d", str(file))
    assert up.returncode == 0, up.stdout + up.stderr
    assert run.ps(file)["worker"]["state"] == "healthy"
    bus = ZenohBus.open(ZenohSettings(connect=[f"tcp/127.0.0.1:{run.port}"]))
    try:
        assert query_config(bus, run.head, "worker").mode == "idle"
        bus.put(f"escher/{run.head}/worker/hang", b"")
        wait_for(lambda: run.ps(file)["worker"]["restarts"] == 1, timeout=60,
                 what="the hung worker to be restarted")
        wait_for(lambda: run.ps(file)["worker"]["state"] == "healthy", timeout=30,
                 what="the restarted worker to be healthy")
        assert query_config(bus, run.head, "worker").mode == "idle", "the new one answers"
    finally:
        bus.close()
    assert run.lines("starts") == ["start", "start"]
