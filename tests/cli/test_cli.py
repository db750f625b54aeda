"""The command line: bad arguments get one line, and the inspection tools on a live head."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import uuid
from pathlib import Path

import pytest
from escher_support import free_port

pytestmark = pytest.mark.system

REPO = Path(__file__).resolve().parents[2]


def escher(*args: str, env: dict[str, str] | None = None, timeout: float = 60.0) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "escher.cli", *args], env=env, capture_output=True,
                          text=True, timeout=timeout)


@pytest.mark.parametrize("args, expected", [
    (["hz"], "required: keyexpr"),
    (["topics", "--window", "-1"], "positive number of seconds"),
    (["config", "fel-pan", "--set", "gain"], "NAME=VALUE"),
    (["config", "fel-pan", "--set", "learning_rate=Infinity"], "expected a finite number"),
    (["config", "fel-pan", "--set", "learning_rate=-inf"], "expected a finite number"),
    (["config", "fel-pan", "--set", "learning_rate=NaN"], "expected a finite number"),
    (["config", "fel-pan", "--set", "learning_rate=1e999"], "expected a finite number"),
    (["config", "fel-pan", "--set", "delay_frames=" + "9" * 4000], "expected a finite number"),
    (["run", "no-such-service"], "unknown service"),
    (["run", "fel", "--joint", "neck"], "invalid choice"),
    (["run", "fel", "--joint", "pan", "--schedule", "fast@x"], "MODE@FRAME"),
    (["run", "plant", "--connect", "nowhere"], "PROTOCOL/ADDRESS:PORT"),
    (["up", "no/such/stack.yaml"], "no/such/stack.yaml"),
])
def test_bad_arguments_give_one_line(args, expected):
    done = escher(*args)
    assert done.returncode == 2
    assert "Traceback" not in done.stderr
    assert expected in done.stderr
    assert len([line for line in done.stderr.splitlines() if line.startswith("escher")]) == 1


def test_schemas_export(tmp_path):
    done = escher("schemas", "export", str(tmp_path))
    assert done.returncode == 0
    assert (tmp_path / "escher.Frame.v1.json").is_file()


def test_snapshot_offline(tmp_path):
    done = escher("snapshot", "--out", str(tmp_path), "--stimulus", "fixed_light")
    assert done.returncode == 0, done.stderr
    import cv2

    both = cv2.imread(str(tmp_path / "both.png"))
    assert both.shape == (480, 960, 3)


@pytest.fixture
def live_head(tmp_path):
    """The default stack (deploy/head.yaml) running in realtime on a private port and head."""
    port, head = free_port(), f"t{uuid.uuid4().hex[:8]}"
    env = {**os.environ, "ESCHER_PORT": str(port), "ESCHER_HEAD": head,
           "ESCHER_STATE_DIR": str(tmp_path / "state")}
    env.pop("ESCHER_CONNECT", None)
    stack = str(REPO / "deploy" / "head.yaml")
    up = escher("up", stack, "-d", env=env, timeout=120)
    try:
        assert up.returncode == 0, up.stdout + up.stderr
        yield head, {**env, "ESCHER_CONNECT": f"tcp/127.0.0.1:{port}"}, stack
    finally:
        down = escher("down", stack, env=env, timeout=120)
        assert down.returncode == 0, down.stderr


def test_inspection_tools_on_the_default_stack(live_head):
    head, env, stack = live_head
    ps = escher("ps", stack, "--json", env=env)
    states = {row["name"]: row["state"] for row in json.loads(ps.stdout)["services"]}
    assert set(states) >= {"router", "plant", "vision", "fel-pan", "fel-tilt",
                           "fel-vergence_left", "fel-vergence_right"}
    assert all(state in ("running", "healthy") for state in states.values()), states

    topics = escher("topics", "--window", "1", env=env)
    assert topics.returncode == 0
    lines = {line.split()[0]: line for line in topics.stdout.splitlines()[1:]}
    assert "escher.Frame" in lines[f"escher/{head}/plant/camera/left"]
    assert "escher.TargetObservation" in lines[f"escher/{head}/vision/right/target"]
    assert "(liveliness token)" in lines[f"escher/{head}/alive/plant"]

    echo = escher("echo", f"escher/{head}/joint/pan/command", "-n", "3", "--timeout", "10", env=env)
    rows = [json.loads(line) for line in echo.stdout.splitlines()]
    assert len(rows) == 3 and all(r["message"]["schema"] == "escher.JointCommand" for r in rows)

    hz = escher("hz", f"escher/{head}/clock", "--window", "2", env=env)
    rate = float(hz.stdout.split("average rate")[1].split("Hz")[0])
    assert 10 < rate < 60  # a realtime head publishes its clock at about 30 Hz

    config = escher("config", "fel-tilt", "--head", head, "--mode", "fixed", env=env)
    assert json.loads(config.stdout)["mode"] == "fixed"
    bad = escher("config", "fel-tilt", "--head", head, "--mode", "sideways", env=env)
    assert bad.returncode == 1 and "unknown mode" in json.loads(bad.stdout)["error"]
    health = escher("health", f"escher/{head}/alive/vision", env=env)
    assert health.returncode == 0

    # One name per process: whatever `ps` shows, `config` and `logs` take.
    for name in sorted(set(states) - {"router"}):
        reply = escher("config", name, "--head", head, env=env)
        assert reply.returncode == 0 and json.loads(reply.stdout)["service"] == name, (name, reply.stderr)
        logs = escher("logs", stack, name, "--tail", "1", env=env)
        assert logs.returncode == 0 and logs.stdout.startswith(f"{name} | "), (name, logs.stdout, logs.stderr)
