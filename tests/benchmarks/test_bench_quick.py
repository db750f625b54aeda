"""`escher bench --quick` runs end to end and reports every figure of issue 9.

No timing is asserted (a benchmark is not a timed test): only that each figure has a
number or an explicit reason why it was not measured, and that the report renders.
"""

from __future__ import annotations

import json
import sys

import pytest
from background import background
from test_bench_realtime_heads import check_quick_realtime_heads

pytestmark = pytest.mark.system

FIGURES = {
    "lockstep_speed", "messaging_floor", "realtime_rate", "realtime_late", "latency_p50", "latency_p99",
    "image_and_vision", "controller_step", "memory_recognition", "rss_plant", "rss_others",
    "scaling_image_size", "scaling_hidden_units", "scaling_heads", "realtime_heads", "crossing_hosts",
}


@pytest.mark.timeout(900)
@background([sys.executable, "-m", "escher.benchmarks", "--quick", "--out", "results.json"])
def test_quick_bench_reports_every_figure(background_job):
    # It runs from the session's start, niced, beside the other tests (tests/background.py):
    # its figures mean nothing then, and none is asserted; each must be there or say why not.
    code, stdout, stderr = background_job.wait(timeout=880)
    assert code == 0, stdout[-3000:] + stderr[-5000:]
    out = background_job.folder / "results.json"
    doc = json.loads(out.read_text())
    assert doc["quick"] is True and not doc["errors"]
    machine = doc["machine"]
    for key in ("cpu_model", "cores", "python", "numpy", "opencv", "zenoh", "load_average_start"):
        assert machine[key] is not None, key
    assert set(doc["figures"]) == FIGURES
    for name, fig in doc["figures"].items():
        if fig["value"] is None:
            assert fig["not_measured"], name
        else:
            assert isinstance(fig["value"], (int, float)), name
    # Measured in --quick: everything except three heads, crossing hosts and (while it is
    # not built) the memory service.
    unmeasured = {n for n, f in doc["figures"].items() if f["value"] is None}
    assert {"scaling_heads", "crossing_hosts"} <= unmeasured <= {"memory_recognition", "scaling_heads",
                                                                  "crossing_hosts"}
    assert doc["figures"]["scaling_heads"]["per_head"].keys() >= {"1", "2"}
    report = out.with_suffix(".md").read_text()
    assert "| figure | ESCHeR | goal | measured | met? |" in report
    assert machine["cpu_model"] in report
    check_quick_realtime_heads(doc, stdout, out)
