"""Shared fixtures: every test gets its own port and head name, so tests never hear
each other, and waits for readiness through liveliness instead of sleeping.

Two tiers: a test is ``system`` (``pytest -m system``) when its file says so
(``pytestmark``) or when it takes a fixture that starts processes (below); the rest,
``pytest -m "not system"``, is the fast unit tier."""

from __future__ import annotations

import os
import signal
import subprocess
import uuid
from collections.abc import Iterator

import background
import pytest
from escher_support import Router, escher_command, free_port, wait_for_port, wait_for_token

# Fixtures that start processes (a router, a stack, a secure deployment, a live head):
# a test that takes one is a system test, wherever it is.
SYSTEM_FIXTURES = frozenset({"router", "stack", "run", "secure_stack", "live_head"})


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    for item in items:
        if SYSTEM_FIXTURES.intersection(getattr(item, "fixturenames", ())):
            item.add_marker(pytest.mark.system)


@pytest.hookimpl(trylast=True)  # after -m / -k / --deselect have chosen the tests
def pytest_collection_finish(session: pytest.Session) -> None:
    # Long lockstep jobs (tests/background.py) start now and run beside the suite.
    background.collect(session.items, start=not session.config.option.collectonly)


_PASSED: set[str] = set()


def pytest_runtest_logreport(report: pytest.TestReport) -> None:
    if report.when == "call" and report.passed:
        _PASSED.add(report.nodeid)


def pytest_sessionfinish(session: pytest.Session) -> None:
    background.finish(_PASSED)


@pytest.fixture
def background_job(request: pytest.FixtureRequest) -> background.Job:
    """A background test's job (tests/background.py)."""
    return background.job_of(request.node)


@pytest.fixture
def head() -> str:
    return f"t{uuid.uuid4().hex[:10]}"


@pytest.fixture
def router(head: str) -> Iterator[Router]:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    proc = subprocess.Popen(
        escher_command("router", "--listen", endpoint, "--head", head),
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, start_new_session=True,
    )
    r = Router(endpoint, head, proc)
    wait_for_port(endpoint, proc)
    bus = r.client()
    try:
        assert wait_for_token(bus, f"escher/{head}/alive/router"), "router did not come up"
    finally:
        bus.close()
    yield r
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGTERM)
        try:
            proc.wait(5)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
