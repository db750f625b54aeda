"""A researcher's own controller (docs/examples/pd_controller.py), registered through
ESCHER_SERVICES alone, drives the real head in lockstep in place of the learning
controllers, and is scored by the same scorer beside the paper's linear reflex on the
same scenario: it keeps the target nearer the fovea than the crude reflex does."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from escher.launch import harness
from escher.schemas.messages import JOINTS
from escher.services.experiment import score
from escher.services.experiment.plan import HELD, LINEAR, Run, _joints
from escher.services.experiment.stack import compose
from escher.services.plant.stimuli import Scenario, SmoothLight

EXAMPLES = Path(__file__).resolve().parents[2] / "docs" / "examples"
pytestmark = pytest.mark.system


def _run(folder: Path, seed: int, plugin: bool) -> float:
    """RMS image error (px, both eyes) over the last 10 s of 20 s of a smoothly moving light,
    pan held; tilt and the eyes under the plug-in, or under the FEL reflex alone."""
    scenario = Scenario(name="smooth_light", seed=seed, duration_s=21.0, stimulus=SmoothLight())
    run = Run(name="pd", experiment="fixation", scenario=scenario, duration_s=20.0,
              joints=_joints(HELD, LINEAR, LINEAR, LINEAR), score_from_s=10.0)
    port, head = harness.free_port(), f"pd{os.getpid()}{int(plugin)}"
    stack = compose(run, folder, port, head, folder / "ck")
    services, needs = stack["services"], stack["services"]["plant"]["depends_on"]
    if plugin:
        for joint in JOINTS:  # the learning controllers out, the plug-in in
            body = services.pop(f"fel-{joint}")
            needs.pop(f"fel-{joint}")
            if joint != "pan":  # (pan is held still: nothing to command)
                services[f"pd-{joint}"] = {**body, "command": f"escher run pd --joint {joint}"}
                needs[f"pd-{joint}"] = {"condition": "service_healthy"}
        services["plant"]["command"] = services["plant"]["command"].replace("--participants 4", "--participants 3")
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "scenario.json").write_text(scenario.model_dump_json())
    env = {**os.environ, "ESCHER_SERVICES": "pd_controller:SPEC", "ESCHER_STATE_DIR": str(folder / "state"),
           "PYTHONPATH": os.pathsep.join(filter(None, [str(EXAMPLES), os.environ.get("PYTHONPATH")]))}
    code = harness.run(stack, folder, exit_code_from="plant", log=folder / "stack.log", env=env)
    assert code == 0, (folder / "stack.log").read_text()[-3000:]
    return score.rms_px(score.load(folder / "run.mcap"), ("left", "right"), 10.0)


@pytest.mark.timeout(900)
@pytest.mark.parametrize("seed", [8])  # (its gains were chosen on seed 3)
def test_a_plugin_controller_tracks_the_light_better_than_the_reflex(tmp_path: Path, seed: int):
    plugin = _run(tmp_path / "pd", seed, plugin=True)
    reflex = _run(tmp_path / "reflex", seed, plugin=False)
    print(f"seed {seed}: RMS error over the last 10 s, plug-in PD {plugin:.1f} px, FEL reflex {reflex:.1f} px")
    assert plugin < 20.0, f"the plug-in controller let the target wander ({plugin:.1f} px RMS)"
    assert plugin < reflex
