"""A new service is one module plus one registration: the throwaway thermometer
(``thermometer.py``), registered through ``ESCHER_SERVICES`` alone, starts from a stack
file that names no health check, is healthy by its own token, publishes its own message
and answers its config, and stops with ``escher down``."""

from __future__ import annotations

import os
import subprocess
import sys
import threading
from pathlib import Path

import pytest
import yaml
from escher_support import free_port

from escher.bus import ZenohBus
from escher.node import query_config
from escher.schemas import codec
from escher.zconf import ZenohSettings

import thermometer

HERE = Path(__file__).resolve().parent


def _escher(env: dict[str, str], cwd: Path, *args: str, timeout: float = 120) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "escher.cli", *args], env=env, cwd=cwd, text=True,
                          capture_output=True, timeout=timeout, check=False)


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
    (tmp_path / "stack.yaml").write_text(yaml.safe_dump(stack, sort_keys=False))
    up = _escher(env, tmp_path, "up", "-d", "stack.yaml")
    try:
        assert up.returncode == 0, up.stdout + up.stderr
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
        ps = _escher(env, tmp_path, "ps", "stack.yaml")
        assert "thermometer" in ps.stdout and "healthy" in ps.stdout, ps.stdout
    finally:
        down = _escher(env, tmp_path, "down", "stack.yaml")
    assert down.returncode == 0, down.stdout + down.stderr
