"""An experiment run names its head (the scenario's) and vision's datasheet; the default names none."""

from __future__ import annotations

import json
from pathlib import Path

from escher.services.experiment.plan import Run, plan
from escher.services.experiment.stack import compose, head_files
from escher.services.optics import HeadDescription, LensModel, load_head

HEADS = Path(__file__).resolve().parents[2] / "deploy" / "heads"


def commands(stack: dict) -> dict[str, str]:
    return {name: body["command"] for name, body in stack["services"].items()}


def test_a_run_on_escher_s_head_names_no_head_anywhere(tmp_path):
    for run in plan(0, quick=True):
        assert head_files(run) == {}
        stack = compose(run, tmp_path, 7447, "h", tmp_path / "ck")
        assert not any("--head-file" in c for c in commands(stack).values())
        dumped = run.model_dump(mode="json")
        assert "datasheet" not in dumped and "head" not in dumped["scenario"]


def test_the_head_goes_to_plant_vision_and_oracles_and_the_datasheet_to_vision_only(tmp_path):
    base = {r.name: r for r in plan(0, quick=True)}["oracle_pendulum"]
    wide = str(HEADS / "wide_baseline.yaml")
    off = HeadDescription(name="off", lens=LensModel(magnification=7.7 * 1.2))
    run = base.model_copy(update={"scenario": base.scenario.model_copy(update={"head": wide})})
    stack = commands(compose(run, tmp_path, 7447, "h", tmp_path / "ck"))
    flag = f"--head-file {tmp_path.resolve() / 'head.json'}"
    assert flag in stack["plant"] and flag in stack["vision"]
    assert all(flag in stack[f"oracle-{j}"] for j in ("pan", "tilt", "vergence_left", "vergence_right"))
    files = head_files(run)
    assert set(files) == {"head.json"}
    assert HeadDescription.model_validate_json(files["head.json"]) == load_head(wide)

    run = run.model_copy(update={"datasheet": off})
    stack = commands(compose(run, tmp_path, 7447, "h", tmp_path / "ck"))
    assert flag in stack["plant"] and flag in stack["oracle-pan"] and flag not in stack["vision"]
    assert f"--head-file {tmp_path.resolve() / 'datasheet.json'}" in stack["vision"]
    assert HeadDescription.model_validate_json(head_files(run)["datasheet.json"]) == off
    # A plan that names them dumps them, and reads back the same (analyze reads plan.json).
    again = Run.model_validate(json.loads(json.dumps(run.model_dump(mode="json"))))
    assert again == run and again.datasheet == off and again.scenario.head == wide


def test_fel_controllers_never_get_the_head(tmp_path):
    base = plan(0, quick=True)[0]  # fixation: learning controllers
    run = base.model_copy(update={"scenario": base.scenario.model_copy(
        update={"head": str(HEADS / "small_fast.yaml")})})
    stack = commands(compose(run, tmp_path, 7447, "h", tmp_path / "ck"))
    assert "--head-file" in stack["plant"]
    assert not any("--head-file" in c for name, c in stack.items() if name.startswith(("fel-", "oracle-")))
