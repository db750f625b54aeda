"""The learning side never sees the model: no lens, kinematics, truth or oracle, no degrees.

The paper's claim is that the head learns with no calibration, so the controllers and the
memory must work from pixels and encoder readings alone. These tests fail if anything
under services/fel or services/memory (or anything they import) pulls in the plant's
lens, kinematics, ground truth or the oracle, or reads the observation's ``error_deg``
(which is there for display and scoring) or the ground-truth key.
"""

from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
LEARNING = [ROOT / "services" / "fel", ROOT / "services" / "memory"]
FORBIDDEN_MODULES = (
    "escher.services.optics.lens", "escher.services.optics.kinematics", "escher.services.optics.truth",
    "escher.services.oracle.gaze", "escher.services.oracle", "escher.services.plant.head",
    "escher.services.optics", "pybullet",
)
FORBIDDEN_NAMES = {"error_deg", "TRUTH", "GroundTruth", "EyeTruth"}


def _sources() -> list[Path]:
    return sorted(p for folder in LEARNING for p in folder.rglob("*.py"))


def test_learning_services_do_not_import_the_model_even_indirectly():
    modules = ["escher.services.fel.service", "escher.services.fel.core", "escher.services.fel.signals",
               "escher.services.memory.service", "escher.services.memory.core"]
    code = ("import importlib, json, sys\n"
            f"for m in {modules!r}: importlib.import_module(m)\n"
            "print(json.dumps(sorted(sys.modules)))")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=True)
    loaded = json.loads(done.stdout.strip().splitlines()[-1])
    leaked = [m for m in loaded if m.startswith(FORBIDDEN_MODULES)]
    assert not leaked, f"the learning side loads the model: {leaked}"


@pytest.mark.parametrize("path", _sources(), ids=lambda p: str(p.relative_to(ROOT)))
def test_learning_sources_never_name_degrees_or_truth(path):
    tree = ast.parse(path.read_text(), filename=str(path))
    named = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute):
            named.add(node.attr)
        elif isinstance(node, ast.Name):
            named.add(node.id)
        elif isinstance(node, ast.alias):
            named.add(node.name.rsplit(".", 1)[-1])
        elif isinstance(node, ast.Constant) and isinstance(node.value, str) and node.value in FORBIDDEN_NAMES:
            named.add(node.value)
    assert not named & FORBIDDEN_NAMES, f"{path.name} uses {sorted(named & FORBIDDEN_NAMES)}"


def test_the_boundary_check_would_catch_a_leak(tmp_path):
    # The AST check itself: a file that reads error_deg is caught.
    leak = tmp_path / "leak.py"
    leak.write_text("def f(obs):\n    return obs.error_deg[0]\n")
    with pytest.raises(AssertionError):
        test_learning_sources_never_name_degrees_or_truth(leak)
