"""`escher router`: one alive/router token per head it serves."""

from __future__ import annotations

import os
import signal
import subprocess
import uuid

import pytest
from escher_support import escher_command, free_port, wait_for_port, wait_for_token

from escher.bus import ZenohBus
from escher.zconf import ZenohSettings

pytestmark = pytest.mark.system


def test_a_shared_router_declares_its_token_for_every_head() -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    heads = [f"t{uuid.uuid4().hex[:8]}" for _ in range(2)]
    proc = subprocess.Popen(escher_command("router", "--listen", endpoint, "--head", heads[0],
                                           "--head", heads[1]),
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, start_new_session=True)
    try:
        wait_for_port(endpoint, proc)
        bus = ZenohBus.open(ZenohSettings(connect=[endpoint]))
        try:
            for head in heads:
                assert wait_for_token(bus, f"escher/{head}/alive/router"), head
        finally:
            bus.close()
    finally:
        os.killpg(proc.pid, signal.SIGTERM)
        proc.wait(10)
    assert proc.returncode == 0


def test_a_bad_head_name_is_one_line_and_exit_2() -> None:
    done = subprocess.run(escher_command("router", "--listen", f"tcp/127.0.0.1:{free_port()}",
                                         "--head", "good", "--head", "bad/name"),
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 2
    lines = [line for line in done.stderr.splitlines() if not line.startswith("pybullet")]
    assert len(lines) == 1 and "bad/name" in lines[0], done.stderr


def test_the_default_router_listens_on_loopback_only() -> None:
    import json
    from pathlib import Path

    from escher.launch.stack import load_stack

    conf = ZenohSettings(mode="router").to_zenoh()
    assert json.loads(conf.get_json("listen/endpoints")) == ["tcp/127.0.0.1:7447"]
    head = load_stack(Path(__file__).resolve().parents[2] / "deploy" / "head.yaml", environ={})
    command = head.services["router"].command
    assert command[command.index("--listen") + 1] == "tcp/127.0.0.1:7447"
