"""A stack over several hosts: which services a host's launcher runs and what it waits for."""

from __future__ import annotations

from pathlib import Path

import pytest

from escher.errors import StackError
from escher.launch.stack import load_stack
from escher.launch.supervisor import UpOptions, remote_dependencies, selected_services

ROOT = Path(__file__).resolve().parents[2]

STACK = """
name: split
services:
  router:
    command: r
    x-escher: {host: a, liveliness: alive/router}
  plant:
    command: p
    depends_on: {router: {condition: service_healthy}}
    x-escher: {host: a}
  ctl:
    command: c
    depends_on: {router: {condition: service_healthy}, plant: {condition: service_started}}
    x-escher: {host: b, liveliness: alive/ctl}
  tool:
    command: t
"""


def _load(tmp_path: Path, text: str = STACK, host: str | None = None):
    path = tmp_path / "stack.yaml"
    path.write_text(text)
    return load_stack(path, environ={}, host=host)


def test_each_host_runs_its_own_services(tmp_path: Path) -> None:
    whole = _load(tmp_path)
    assert whole.hosts == ["a", "b"]
    assert set(selected_services(whole, UpOptions())) == {"router", "plant", "ctl", "tool"}
    a = _load(tmp_path, host="a")
    assert a.name == "split-a"
    assert selected_services(a, UpOptions()) == ["router", "plant"]
    assert remote_dependencies(a, ["router", "plant"]) == {}


def test_a_remote_dependency_needs_a_liveliness_key(tmp_path: Path) -> None:
    b = _load(tmp_path, host="b")
    names = selected_services(b, UpOptions())
    assert names == ["ctl"]
    with pytest.raises(StackError, match="'plant', which runs on host 'a' and has no "
                                         "x-escher.liveliness"):
        remote_dependencies(b, names)
    fixed = _load(tmp_path, STACK.replace("x-escher: {host: a}",
                                          "x-escher: {host: a, liveliness: alive/plant}"), "b")
    assert remote_dependencies(fixed, ["ctl"]) == {"router": "alive/router",
                                                   "plant": "alive/plant"}


def test_exit_codes_do_not_cross_hosts(tmp_path: Path) -> None:
    text = STACK.replace("plant: {condition: service_started}",
                         "plant: {condition: service_completed_successfully}")
    b = _load(tmp_path, text, "b")
    with pytest.raises(StackError, match="service_completed_successfully cannot cross hosts"):
        remote_dependencies(b, ["ctl"])


def test_unknown_host_and_misplaced_service_say_what_is_valid(tmp_path: Path) -> None:
    with pytest.raises(StackError, match=r"no service is placed on host 'c' \(hosts in this "
                                         r"file: a, b\)"):
        _load(tmp_path, host="c")
    with pytest.raises(StackError, match="'router' is placed on host 'a', not 'b'"):
        selected_services(_load(tmp_path, host="b"), UpOptions(services=["router"]))


def test_two_hosts_file_splits_robot_and_workstation() -> None:
    env = {"ESCHER_ROUTER": "tcp/10.0.0.1:7447"}
    robot = load_stack(ROOT / "deploy" / "two-hosts.yaml", environ=env, host="robot")
    work = load_stack(ROOT / "deploy" / "two-hosts.yaml", environ=env, host="workstation")
    assert selected_services(robot, UpOptions()) == ["router", "vision", "plant"]
    assert set(selected_services(work, UpOptions())) == {
        "fel-pan", "fel-tilt", "fel-vergence_left", "fel-vergence_right", "memory"}
    assert remote_dependencies(work, selected_services(work, UpOptions())) == {
        "router": "escher/head/alive/router"}
    for stack in (robot, work):
        assert stack.x.connect == ["tcp/10.0.0.1:7447"]
        for svc in stack.services.values():
            if "ESCHER_CONNECT" in svc.environment:
                assert svc.environment["ESCHER_CONNECT"] == "tcp/10.0.0.1:7447"
    assert robot.services["router"].command[-4:-2] == ["--listen", "tcp/10.0.0.1:7447"]
