"""Fixtures for the launcher tests; the fixture's cleanup runs ``down`` so that a
failing test leaves no process behind."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest
from launch_support import StackRun


@pytest.fixture
def run(tmp_path: Path) -> Iterator[StackRun]:
    stack = StackRun(tmp_path)
    yield stack
    for file in stack.files:
        if (tmp_path / "state").is_dir():
            stack.escher("down", str(file), timeout=60)
