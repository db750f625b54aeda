"""The committed reproduction report describes the code as it is.

``docs/reproduction/`` is a full ``escher reproduce`` run. If the plan (runs, durations,
modes, seeds, scenarios) changes and the report is not regenerated, the committed numbers
silently describe other code: this test fails first.
"""

from __future__ import annotations

import json
from pathlib import Path

from escher.services.experiment.cli import plan_document

REPORT = Path(__file__).resolve().parents[2] / "docs" / "reproduction"


def test_committed_plan_matches_the_code():
    committed = json.loads((REPORT / "plan.json").read_text())
    assert committed["quick"] is False and committed["memory"] is True, "the committed report is a full run"
    assert committed["seeds"] == [0, 1, 2, 3, 4]
    expected = json.loads(json.dumps(plan_document(committed["seeds"], quick=False, memory=True)))
    assert committed == expected, ("docs/reproduction/ was made by other code: regenerate it with "
                                   "`escher reproduce --out docs/reproduction` (then drop the recordings)")


def test_committed_report_has_every_seed_and_the_memory():
    metrics = json.loads((REPORT / "metrics.json").read_text())
    assert metrics["meta"]["seeds"] == 5 and metrics["meta"]["memory"] is True
    assert len(metrics["memory"]["per_seed"]) == 5
    report = (REPORT / "report.md").read_text()
    assert "Sensorimotor memory" in report and "Quick run" not in report
