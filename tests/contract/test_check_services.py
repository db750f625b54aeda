"""Every registered service conforms to its spec (escher.check), as every registered
Gymnasium environment passes check_env; and the checker catches each way to break one."""

from __future__ import annotations

import misbehaving
import pytest

from escher.check import check_argv, check_service, instances
from escher.spec import REGISTRY, ServiceSpec

CASES = [(spec, instance) for spec in REGISTRY if spec.module for instance in instances(spec)]


@pytest.mark.system  # (every service's core runs: the plant's simulation, vision's flow, ...)
@pytest.mark.timeout(300)
@pytest.mark.parametrize(("spec", "instance"), CASES,
                         ids=[spec.identity(instance) for spec, instance in CASES])
def test_every_registered_service_conforms(spec: ServiceSpec, instance: str | None, tmp_path):
    report = check_service(spec, check_argv(spec, instance, str(tmp_path)))
    assert report.ok, str(report)
    # It was really exercised: bad input reached it (where it reads) and it answered.
    assert report.dropped > 0 or not any(p.key != "**" for p in spec.inputs), report
    assert report.published or spec.name in ("recorder",), report


def test_the_built_in_services_are_registered():
    names = set(REGISTRY.names())
    assert {"plant", "vision", "fel", "oracle", "memory", "recorder", "view"} <= names
    assert len({i for spec in REGISTRY for i in spec.identities()}) == sum(len(s.identities()) for s in REGISTRY)


@pytest.mark.parametrize(("fault", "problem"), [
    ("undeclared", "'clock', which is not a declared output"),
    ("crash", "RuntimeError"),
    ("deaf", "bad inputs"),
    ("slow_stop", "after a stop request"),
    ("lax_config", "a set of an unknown parameter was not refused"),
    ("fixed_settable", "a set of 'hidden', not settable was not refused"),
])
def test_the_checker_catches_a_broken_contract(fault: str, problem: str):
    report = check_service(misbehaving.SPEC, ["--fault", fault])
    assert not report.ok
    assert problem in str(report), str(report)


def test_a_conforming_service_passes_the_checker_that_fails_the_others():
    report = check_service(misbehaving.SPEC, ["--fault", "undeclared"])
    assert not report.ok
    import thermometer

    assert check_service(thermometer.SPEC, list(thermometer.SPEC.check_args)).ok
