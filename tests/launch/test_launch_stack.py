"""Parsing a stack file: Compose forms, interpolation, and errors that say what is wrong."""

from __future__ import annotations

from pathlib import Path

import pytest

from escher.errors import StackError
from escher.launch.graph import closure, start_order, stop_waves
from escher.launch.interpolate import interpolate
from escher.launch.stack import load_stack, parse_duration


def _load(tmp_path: Path, text: str, env: dict[str, str] | None = None):
    path = tmp_path / "stack.yaml"
    path.write_text(text)
    return load_stack(path, environ=env or {})


@pytest.mark.parametrize(("text", "expected"), [
    ("${A}", "a"), ("$A-x", "a-x"), ("${UNSET:-d}", "d"), ("${EMPTY:-d}", "d"),
    ("${EMPTY-d}", ""), ("${UNSET-d}", "d"), ("${A:+alt}", "alt"), ("${UNSET:+alt}", ""),
    ("$$A", "$A"), ("${UNSET:-${A}}", "a"), ("cost $5", "cost $5"), ("${A:?gone}", "a"),
])
def test_interpolation_forms(text: str, expected: str) -> None:
    assert interpolate(text, {"A": "a", "EMPTY": ""}) == expected


def test_required_variable_names_itself() -> None:
    with pytest.raises(StackError, match="variable B is required: give B"):
        interpolate("${B:?give B}", {})


def test_file_interpolation_env_wins_over_dotenv(tmp_path: Path) -> None:
    (tmp_path / ".env").write_text("PORT=1\nHEAD='from-dotenv'\n# comment\n")
    stack = _load(tmp_path, """
services:
  s:
    command: run --port ${PORT} --head ${HEAD} --lit $$HOME ${MISSING:-x}
""", env={"PORT": "7000"})
    assert stack.services["s"].command == ["run", "--port", "7000", "--head", "from-dotenv",
                                           "--lit", "$HOME", "x"]


def test_unset_variable_is_a_warning_not_an_error(tmp_path: Path) -> None:
    stack = _load(tmp_path, "services:\n  s:\n    command: echo ${NOPE}\n")
    assert stack.services["s"].command == ["echo"]
    assert any("NOPE" in w for w in stack.warnings)


def test_compose_forms(tmp_path: Path) -> None:
    stack = _load(tmp_path, """
name: My_Stack
x-escher: {connect: tcp/127.0.0.1:9, health_timeout: 1m}
x-anchors: &common {restart: on-failure}
services:
  router: {command: [escher, router], image: ignored, ports: ["7447:7447"]}
  plant:
    <<: *common
    command: "escher plant --name 'two words'"
    environment: [A=1, B]
    depends_on: [router]
    stop_grace_period: 500ms
    x-escher: {liveliness: "escher/h/alive/plant", max_restarts: 2, backoff_seconds: 0.1}
  ctl:
    command: ctl
    environment: {N: 3, EMPTY: null}
    restart: "no"
    depends_on:
      plant: {condition: service_healthy}
      router: {condition: service_started}
    healthcheck: {test: ["CMD-SHELL", "true"], interval: 2s, retries: 2}
""")
    assert stack.name == "my_stack"
    assert stack.x.connect == ["tcp/127.0.0.1:9"] and stack.x.health_timeout == 60.0
    plant, ctl = stack.services["plant"], stack.services["ctl"]
    assert plant.command == ["escher", "plant", "--name", "two words"]
    assert plant.environment == {"A": "1", "B": None} and plant.restart == "on-failure"
    assert plant.stop_grace_period == 0.5 and plant.x.max_restarts == 2
    assert plant.uses_liveliness and plant.has_health
    assert ctl.environment == {"N": "3", "EMPTY": None}
    assert ctl.depends_on["plant"].condition == "service_healthy"
    assert ctl.probe == ["/bin/sh", "-c", "true"] and ctl.healthcheck.interval == 2.0
    env = stack.service_env(plant, {"B": "from-launcher", "PATH": "/bin"})
    assert env["A"] == "1" and env["B"] == "from-launcher" and env["ESCHER_SERVICE"] == "plant"
    assert start_order(stack.services) == ["router", "plant", "ctl"]
    assert stop_waves(stack.services, stack.services) == [["ctl"], ["plant"], ["router"]]
    assert closure(stack.services, ["plant"]) == ["router", "plant"]


@pytest.mark.parametrize(("text", "message"), [
    ("servics: {}\n", "unknown top-level key 'servics'; valid keys are name, services"),
    ("services:\n  s: {command: x, restrat: always}\n", "unknown key 'restrat'"),
    ("services:\n  s: {command: x, restart: sometimes}\n", "restart"),
    ("services:\n  s: {image: x}\n", "service 's' has no command"),
    ("services:\n  a: {command: x, depends_on: [b]}\n  b: {command: x, depends_on: [a]}\n",
     "cycle: a -> b -> a"),
    ("services:\n  a: {command: x, depends_on: [ghost]}\n", "depends on 'ghost'"),
    ("services:\n  a: {command: x, healthcheck: {test: [BOGUS]}}\n", "healthcheck.test must"),
    ("services:\n  a: {command: x, x-escher: {max_restart: 1}}\n", "max_restart"),
    ("services:\n  a: {command: x, stop_grace_period: soon}\n", "duration"),
    ("services: [a]\n", "'services' must be a non-empty mapping"),
    ("services:\n  a: {command: 'x\n", "not valid YAML"),
])
def test_bad_files_raise_clear_stack_errors(tmp_path: Path, text: str, message: str) -> None:
    with pytest.raises(StackError, match=None) as info:
        _load(tmp_path, text)
    assert message in str(info.value)


def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(StackError, match="cannot read stack file"):
        load_stack(tmp_path / "nope.yaml")


@pytest.mark.parametrize(("value", "seconds"), [("1m30s", 90.0), ("500ms", 0.5), (2, 2.0),
                                                ("1.5s", 1.5), ("1h", 3600.0)])
def test_durations(value: object, seconds: float) -> None:
    assert parse_duration(value) == seconds


def test_a_log_file_name_never_leaves_the_state_folder(tmp_path: Path) -> None:
    from escher.errors import StackError
    from escher.launch.state import StatePaths

    paths = StatePaths(tmp_path)
    assert paths.service_log("fel-pan") == tmp_path / "logs" / "fel-pan.log"
    for name in ("../x", "a/b", "..", "", "/etc/x"):
        with pytest.raises(StackError):
            paths.service_log(name)
