"""The figures and the report when nothing was measured: every figure says why."""

from __future__ import annotations

from escher.benchmarks import report, suite


def empty_doc(errors: dict[str, str] | None = None) -> dict:
    return {"quick": True, "date": "2025-01-01T00:00:00+00:00", "total_seconds": 0.0,
            "machine": {**suite.machine(), "load_average_end": [0.0, 0.0, 0.0]},
            "settings": {}, "results": {}, "errors": errors or {}, "seconds": {}}


def test_unmeasured_figures_name_their_reason():
    doc = empty_doc({"lockstep": "StackError: plant exited"})
    doc["figures"] = suite.figures(doc)
    for name, fig in doc["figures"].items():
        assert fig["value"] is None and fig["met"] is None, name
        assert fig["not_measured"], name
    assert "plant exited" in doc["figures"]["lockstep_speed"]["not_measured"]
    doc["not_built"] = {"memory": "not built yet: No module named 'escher.services.memory'"}
    assert "not built yet" in suite.figures(doc)["memory_recognition"]["not_measured"]
    assert "--only" in doc["figures"]["image_and_vision"]["not_measured"]
    text = report.render(doc)
    assert "not measured" in text and "Failed benchmarks" in text


def test_unknown_benchmark_names_are_refused():
    try:
        suite.run(only=["lockstep", "nonsense"])
    except ValueError as exc:
        assert "nonsense" in str(exc) and "lockstep" in str(exc)
    else:
        raise AssertionError("an unknown benchmark name was accepted")
