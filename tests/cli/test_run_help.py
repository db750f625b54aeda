"""``escher run --help`` lists the services one can run (the registered specs); ``escher run``
alone says what it expects in one line."""

from __future__ import annotations

import subprocess
import sys

from escher.spec import REGISTRY


def _escher(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "escher.cli", *args], capture_output=True, text=True,
                          timeout=120, check=False)


def test_run_help_lists_every_runnable_service_with_its_summary():
    done = _escher("run", "--help")
    assert done.returncode == 0, done.stderr
    listed = {line.split()[0]: line for line in done.stdout.splitlines() if line.startswith("  ")}
    runnable = [spec for spec in REGISTRY if spec.module]
    assert set(listed) == {spec.name for spec in runnable}
    for spec in runnable:
        assert spec.summary in listed[spec.name]


def test_run_without_a_service_is_one_line():
    done = _escher("run")
    assert done.returncode == 2
    assert len(done.stderr.strip().splitlines()) == 1 and "expected a SERVICE" in done.stderr
    assert "fel" in done.stderr and "Traceback" not in done.stderr
