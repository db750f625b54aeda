"""The fault tests' stack fixture: ``down`` always runs, so a failing test leaves no
process behind."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest
from fault_support import HeadStack


@pytest.fixture
def stack(tmp_path: Path) -> Iterator[HeadStack]:
    head = HeadStack(tmp_path)
    try:
        yield head
    finally:
        head.down()
