"""A new service is one module plus one registration: the throwaway thermometer
(``thermometer.py``), registered through ``ESCHER_SERVICES`` alone, starts from a stack
file that names no health check, is healthy by its own token, publishes its own message
and answers its config, and stops with ``escher down``."""

from __future__ import annotations

import os
import threading
from pathlib import Path

import pytest
import thermometer

from escher.bus import ZenohBus
from escher.launch import harness
from escher.launch.harness import free_port
from escher.node import query_config
from escher.schemas import codec
from escher.zconf import ZenohSettings

HERE = Path(__file__).resolve().parent
pytestmark = pytest.mark.system


@pytest.mark.timeout(240)
def test_a_registered_service_starts_from_a_stack_file_with_no_other_edit(tmp_path: Path):
    port, head = free_port(), f"t{os.getpid()}x{free_port()}"
    endpoint = f"tcp/127.0.0.1:{port}"
    env = {**os.environ, "ESCHER_STATE_DIR": str(tmp_path / "state"),
           "ESCHER_SERVICES": "thermometer:SPEC",
           "PYTHONPATH": os.pathsep.join(filter(None, [str(HERE), os.environ.get("PYTHONPATH")]))}
    for name in ("ESCHER_CONNECT", "ESCHER_HEAD"):
        env.pop(name, None)
    stack = {"name": "contract", "x-escher": {"connect": [endpoint]}, "services": {
        "router": {"command": f"escher router --listen {endpoint} --head {head}"},
        "thermometer": {"command": "escher run thermometer --period 0.05",
                        "environment": {"ESCHER_CONNECT": endpoint, "ESCHER_HEAD": head},
                        "depends_on": {"router": {"condition": "service_healthy"}}},
    }}
    with harness.up(stack, tmp_path, env) as running:
        bus = ZenohBus.open(ZenohSettings(connect=[endpoint]))
        try:
            heard = threading.Event()
            readings: list[thermometer.Temperature] = []

            def on_sample(key: str, payload: bytes) -> None:
                readings.append(codec.decode(payload, thermometer.Temperature))
                heard.set()

            handle = bus.subscribe(f"escher/{head}/sensor/temperature", on_sample)
            assert heard.wait(30), "no temperature heard"
            handle.undeclare()
            reply = query_config(bus, head, "thermometer", timeout=10)
        finally:
            bus.close()
        assert readings[0].celsius == 36.5
        assert reply.ok and reply.mode == "reading" and reply.params == {"celsius": 36.5}
        assert running.ps()["thermometer"]["state"] == "healthy"
    assert all(row["state"] in ("exited", "stopped") for row in running.ps().values()), running.ps()
