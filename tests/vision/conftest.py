"""Shared fixtures of vision's tests: one plant renderer (building its panorama costs ~0.5 s)."""

from __future__ import annotations

import pytest

from escher.services.vision.scenes import Scene


@pytest.fixture(scope="session")
def scene() -> Scene:
    return Scene()
