"""Session settings: the Zenoh mode has its own name, and a peer stays on loopback."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from escher.errors import ConfigError, StackError
from escher.launch.stack import load_stack
from escher.zconf import ZenohSettings

HEAD = Path(__file__).resolve().parents[2] / "deploy" / "head.yaml"


def test_the_controllers_mode_and_the_session_mode_have_separate_names():
    stack = load_stack(HEAD, environ={"ESCHER_FEL_MODE": "held"})
    command = stack.services["fel-pan"].command
    assert command[command.index("--mode") + 1] == "held"
    assert ZenohSettings.from_env({"ESCHER_ZENOH_MODE": "peer"}).mode == "peer"
    assert ZenohSettings.from_env({"ESCHER_FEL_MODE": "held"}).mode == "client"


def test_the_retired_escher_mode_gets_a_clear_error(tmp_path):
    with pytest.raises(ConfigError, match="ESCHER_ZENOH_MODE.*ESCHER_FEL_MODE"):
        ZenohSettings.from_env({"ESCHER_MODE": "peer"})
    with pytest.raises(StackError, match="ESCHER_FEL_MODE"):
        load_stack(HEAD, environ={"ESCHER_MODE": "held"})
    old = tmp_path / "old.yaml"
    old.write_text("services:\n  fel-pan:\n    command: escher run fel --joint pan --mode ${ESCHER_MODE:-adaptive}\n")
    with pytest.raises(StackError, match="old.yaml uses ESCHER_MODE.*ESCHER_FEL_MODE"):
        load_stack(old, environ={})
    env = {**os.environ, "ESCHER_MODE": "held", "ESCHER_STATE_DIR": str(tmp_path / "state")}
    done = subprocess.run([sys.executable, "-m", "escher.cli", "up", str(HEAD)], env=env,
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 2 and "Traceback" not in done.stderr
    assert "ESCHER_FEL_MODE" in done.stderr and len(done.stderr.strip().splitlines()) == 1, done.stderr


def _listening(pid: int) -> set[str]:
    """Local addresses of the TCP sockets in LISTEN state that process ``pid`` holds."""
    inodes = set()
    for fd in Path(f"/proc/{pid}/fd").iterdir():
        try:
            target = os.readlink(fd)
        except OSError:
            continue
        if target.startswith("socket:["):
            inodes.add(target[8:-1])
    found = set()
    for table in ("tcp", "tcp6"):
        for line in Path(f"/proc/net/{table}").read_text().splitlines()[1:]:
            fields = line.split()
            if fields[3] == "0A" and fields[9] in inodes:  # 0A: LISTEN
                found.add(fields[1].rsplit(":", 1)[0])
    return found


def test_a_peer_listens_on_loopback_unless_told_otherwise():
    conf = ZenohSettings(mode="peer").to_zenoh()
    assert json.loads(conf.get_json("listen/endpoints")) == ["tcp/127.0.0.1:0"]
    told = ZenohSettings(mode="peer", listen=["tcp/0.0.0.0:0"]).to_zenoh()
    assert json.loads(told.get_json("listen/endpoints")) == ["tcp/0.0.0.0:0"]
    before = _listening(os.getpid())
    with ZenohSettings(mode="peer").open():
        opened = _listening(os.getpid()) - before
    assert opened == {"0100007F"}, opened  # 127.0.0.1, and nothing else
