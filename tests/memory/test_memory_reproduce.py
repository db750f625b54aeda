"""The memory part of `escher reproduce`: its stacks. (The end-to-end run is part of
tests/experiment/test_reproduce.py, which runs the whole quick reproduction once.)"""

from __future__ import annotations

from escher.services.experiment.memory_plan import memory_plan
from escher.services.experiment.memory_stack import compose_memory


def test_memory_stack_adds_the_memory_before_the_plant(tmp_path):
    train, recall, none = memory_plan(0, quick=True)
    stack = compose_memory(recall, tmp_path, 7447, "h", tmp_path / "ck")
    assert "--mode recall" in stack["services"]["memory"]["command"]
    assert stack["services"]["plant"]["depends_on"]["memory"]["condition"] == "service_healthy"
    assert "memory" not in compose_memory(none, tmp_path, 7447, "h", tmp_path / "ck")["services"]
    assert recall.run.scenario.seed != train.run.scenario.seed  # held-out gestures
