"""The specs are the one place a service's contract is written: the docs' tables, the key
schemas, the ACL, the stack files' names and the launcher's health tokens all agree with
them, and a service registered at run time gets all of it with no other edit."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
import thermometer
import yaml

from escher import security
from escher.launch.stack import load_stack
from escher.schemas.keys import KEY_SCHEMAS
from escher.spec import REGISTRY, Port, Registry, ServiceSpec, generated_docs, process_identity

ROOT = Path(__file__).resolve().parents[2]


def test_the_architecture_tables_are_generated_from_the_specs():
    text = (ROOT / "docs" / "ARCHITECTURE.md").read_text()
    for marker, table in generated_docs().items():
        found = re.search(rf"<!-- generated: {marker} .*?-->\n(.*?)\n<!-- end: {marker} -->", text, re.S)
        assert found, f"docs/ARCHITECTURE.md has no generated {marker} table"
        assert found.group(1) == table, f"the {marker} table is stale: run python -m escher.spec"


def test_every_declared_output_has_the_schema_the_key_layout_names():
    layout = dict(KEY_SCHEMAS)
    for spec in REGISTRY:
        for port in spec.outputs:
            assert layout.get(port.pattern) is port.schema, (spec.name, port.key)


def test_each_identity_may_put_exactly_on_its_declared_outputs():
    for spec in REGISTRY:
        if not spec.secure:
            assert not set(spec.identities()) & set(security.all_identities()), spec.name
            continue
        for instance in spec.instances():
            identity = spec.identity(instance)
            assert security.writes(identity) == [f"escher/*/{k}" for k in spec.writes(instance)]
            joint = spec.lockstep_joint(instance)
            assert (f"escher/*/lockstep/{joint}/{identity}" in security.tokens(identity)) == bool(joint)
    assert security.writes("fel-tilt") == ["escher/*/joint/tilt/command", "escher/*/joint/tilt/diagnostics"]
    assert security.writes("vision-left") == ["escher/*/vision/left/target"]
    assert security.writes("operator") == [] and security.writes("recorder") == []


def test_a_stack_files_service_is_named_as_its_process():
    """One name per process: in every deploy file, a service that runs an escher node has
    the name its spec gives the process, and is healthy by that name's token."""
    for path in sorted((ROOT / "deploy").glob("*.yaml")):
        stack = load_stack(path, {"ESCHER_SECRETS": "/s", "ESCHER_HEAD": "h"})
        for name, service in stack.services.items():
            identity = process_identity(service.command)
            if identity is None:
                continue
            assert name == identity, f"{path.name}: service {name!r} runs as {identity!r}"
            assert service.x.liveliness == f"escher/h/alive/{identity}", (path.name, name)


def test_the_launcher_defaults_health_to_the_processes_token(tmp_path):
    stack_file = tmp_path / "stack.yaml"
    stack_file.write_text(yaml.safe_dump({"services": {
        "left": {"command": "escher run vision --eye left --head other"},
        "ctl": {"command": "python3 -m escher.cli run fel --joint=tilt", "environment": {"ESCHER_HEAD": "mine"}},
        "second-recorder": {"command": "escher run recorder -o x.mcap --name rec2"},
        "router": {"command": "escher router --listen tcp/127.0.0.1:1"},
        "sleeper": {"command": "sleep 100"},
        "declared": {"command": "escher run plant", "x-escher": {"liveliness": "escher/x/alive/custom"}},
    }}))
    services = load_stack(stack_file, {}).services
    assert services["left"].x.liveliness == "escher/other/alive/vision-left"
    assert services["ctl"].x.liveliness == "escher/mine/alive/fel-tilt"
    assert services["second-recorder"].x.liveliness == "escher/head/alive/rec2"
    assert services["router"].x.liveliness == "escher/head/alive/router"
    assert services["sleeper"].x.liveliness is None  # not an escher node: no health unless declared
    assert services["declared"].x.liveliness == "escher/x/alive/custom"


def test_a_service_registered_at_run_time_is_routed_with_no_other_edit():
    try:
        REGISTRY.register(thermometer.SPEC)
        assert "thermometer" in security.all_identities()
        assert security.writes("thermometer") == ["escher/*/sensor/temperature"]
        rules = {rule["id"]: rule for rule in security.acl()["rules"]}
        assert rules["put-thermometer"]["key_exprs"] == ["escher/*/sensor/temperature"]
        assert rules["token-thermometer"]["key_exprs"] == ["escher/*/alive/thermometer"]
        assert process_identity(["escher", "run", "thermometer"]) == "thermometer"
        assert "`sensor/temperature` | `Temperature` | thermometer" in generated_docs()["keys"]
    finally:
        REGISTRY.unregister("thermometer")
    assert "thermometer" not in security.all_identities()


def test_a_spec_refuses_what_cannot_be_one_process():
    from escher.schemas.messages import JointCommand

    with pytest.raises(ValueError, match="names an instance"):
        ServiceSpec(name="x", module=None, summary="", outputs=(Port("joint/{joint}/command", JointCommand),))
    with pytest.raises(ValueError, match="lockstep"):
        ServiceSpec(name="x", module=None, summary="", lockstep="joint")
    with pytest.raises(ValueError, match="lower-case"):
        ServiceSpec(name="Bad_Name", module=None, summary="")
    spec = ServiceSpec(name="x", module=None, summary="", per="joint")
    with pytest.raises(ValueError, match="expected one of"):
        spec.identity("elbow")


def test_two_services_may_not_share_a_name():
    registry = Registry()
    registry._loaded = True  # (no entry points: an empty registry)
    registry.register(thermometer.SPEC)
    other = ServiceSpec(name="thermometer", module="elsewhere", summary="another")
    with pytest.raises(Exception, match="registered twice"):
        registry.register(other)


def test_threads_that_ask_the_registry_at_once_all_see_every_service(monkeypatch):
    """`escher reproduce --jobs` composes runs in threads: one whose question came while
    another thread was loading the entry points once saw no service at all."""
    import threading

    from escher import spec as spec_module

    real = spec_module.entry_points
    loading, go_on = threading.Event(), threading.Event()

    def slow_entry_points(group: str):
        loading.set()
        assert go_on.wait(10)
        return real(group=group)

    monkeypatch.setattr(spec_module, "entry_points", slow_entry_points)
    registry = Registry()
    first: list[list[str]] = []
    loader = threading.Thread(target=lambda: first.append(registry.names()))
    loader.start()
    assert loading.wait(10)
    second: list[list[str]] = []
    asker = threading.Thread(target=lambda: second.append(registry.names()))
    asker.start()
    asker.join(0.5)
    waited = asker.is_alive()
    go_on.set()
    loader.join(10)
    assert waited, f"the second thread did not wait for the loading one (it saw {second})"
    asker.join(10)
    assert first == second and "fel" in first[0] and "plant" in first[0]
