"""`escher reproduce --quick` end to end through real processes, and `escher analyze`."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from background import background

from escher.errors import EscherError
from escher.services.experiment.plan import plan
from escher.services.experiment.stack import compose


def test_plan_is_deterministic_and_complete():
    runs = plan(3, quick=True)
    assert [r.name for r in runs] == [r.name for r in plan(3, quick=True)]
    assert {r.experiment for r in runs} == {"fixation", "saccades", "coordination", "table", "table_extra", "oracle",
                                           "velocity"}
    assert all(r.scenario.seed == 3 for r in runs)
    fixation = runs[0]
    assert fixation.joints["vergence_left"].mode == "linear"
    assert fixation.joints["vergence_right"].mode == "adaptive"


def test_each_controller_has_its_own_seed_and_the_probe_turns_learning_off(tmp_path):
    runs = {r.name: r for r in plan(0)}
    stack = compose(runs["saccades"], tmp_path, 7447, "h", tmp_path / "ck")
    commands = {name: stack["services"][name]["command"] for name in stack["services"]
                if name.startswith(("fel-", "oracle-"))}
    seeds = {name: cmd.split("--seed ")[1].split()[0] for name, cmd in commands.items()}
    assert len(set(seeds.values())) == 4, seeds
    frame = int(runs["saccades"].probe_from_s * 30)
    assert f"--schedule fixed@{frame}" in commands["fel-vergence_right"]
    assert "--schedule" not in commands["fel-vergence_left"]  # the linear reference eye
    assert runs["table_panon_neural"].resume_from == "coordination"
    assert runs["table_panon_neural_scratch"].resume_from is None
    oracle = compose(runs["predictive_pendulum"], tmp_path, 7447, "h", tmp_path / "ck")
    assert "--predict acceleration" in oracle["services"]["oracle-pan"]["command"]


def test_every_learned_run_is_made_with_both_learners_and_resumes_its_own(tmp_path):
    from escher.services.experiment.plan import LEARNED

    runs = {r.name: r for r in plan(2, quick=True)}
    for name in LEARNED:
        paper, radial = runs[name], runs[f"radial_{name}"]
        assert (paper.learner, radial.learner) == ("paper", "radial")
        assert paper.model_dump(exclude={"name", "learner", "resume_from"}) == \
            radial.model_dump(exclude={"name", "learner", "resume_from"}), name
        assert radial.resume_from == (f"radial_{paper.resume_from}" if paper.resume_from else None)
        for learner, run in (("paper", paper), ("radial", radial)):
            stack = compose(run, tmp_path, 7447, "h", tmp_path / "ck")
            fel = [body["command"] for svc, body in stack["services"].items()
                   if svc.startswith("fel-") and "run fel" in body["command"]]
            # The paper's runs keep the commands they always had (the default learner).
            assert fel and all(("--learner radial" in c) == (learner == "radial") for c in fel), fel
    assert not any(r.name.startswith("radial_") for r in runs.values()
                   if r.experiment in ("oracle", "velocity") or r.name.endswith("_linear"))


def test_stack_has_one_process_per_service(tmp_path):
    run = plan(0, quick=True)[2]  # coordination: pan released later
    stack = compose(run, tmp_path, 7447, "h", tmp_path / "ck")
    relative = compose(run, Path(os.path.relpath(tmp_path)), 7447, "h", Path(os.path.relpath(tmp_path / "ck")))
    assert relative == stack, "paths in a stack file are absolute"
    assert set(stack["services"]) == {"router", "recorder", "vision", "plant", "fel-pan", "fel-tilt",
                                      "fel-vergence_left", "fel-vergence_right"}
    assert "--schedule adaptive@" in stack["services"]["fel-pan"]["command"]
    assert "--mode held" in stack["services"]["fel-pan"]["command"]
    assert stack["services"]["plant"]["depends_on"]["recorder"]["condition"] == "service_healthy"


@pytest.mark.system
@pytest.mark.timeout(1800)
@background([sys.executable, "-m", "escher.cli", "reproduce", "--quick"])
def test_reproduce_quick_end_to_end(background_job):
    # As the README's Quick start runs it: no --out, so into reports/<date> under the
    # current folder, a relative path (the services run in each stack file's folder).
    # It runs from the session's start beside the other tests (tests/background.py);
    # about 6 min alone on a quiet machine, a loaded one takes three times that.
    job = background_job
    code, stdout, stderr = job.wait(timeout=1750)
    assert code == 0, stdout[-3000:] + stderr[-3000:]
    (out,) = (job.folder / "reports").glob("reproduce_*")
    metrics = json.loads((out / "metrics.json").read_text())
    summary = metrics["summary"]
    for section in ("fixation", "saccades", "coordination", "table", "jacobian", "oracle", "velocity"):
        assert section in summary
    for name in ("fig4_fixation.png", "fig5_saccades.png", "fig5_learning_curve.png", "fig6_coordination.png",
                 "fig7_table.png", "fig4_fixation_radial.png", "fig5_learning_curve_radial.png",
                 "fig6_coordination_radial.png"):
        assert (out / name).stat().st_size > 5000
    # Both learners side by side: every learned section is there for the radial learner too.
    for section in ("fixation", "saccades", "coordination", "table", "jacobian", "oracle"):
        assert f"radial.{section}" in summary
    assert "radial.velocity" not in summary  # velocity control is the paper learner's only
    assert summary["radial.table"]["panoff_linear"] == summary["table"]["panoff_linear"]  # one reflex run
    report = (out / "report.md").read_text()
    assert "| Fig 7: neural / linear, pan not controlled | 0.28 |" in report
    assert "Quick run: indicative only" in report and "met (quick: indicative)" in report
    # The same rows as the full report: every row of the table has a value.
    from escher.services.experiment.report import ROWS
    for row in ROWS:
        if row.section == "hold":  # an extra run's rows (`--extra hold_release`), not planned here
            assert f"| {row.label} |" not in report, row.label
            continue
        assert f"| {row.label} |" in report, row.label
    # The probe phase (learning off) has enough flashes, and misses are counted, not dropped.
    assert summary["saccades"]["probe_flashes"]["median"] >= 20
    assert "never_acquired_right" in summary["saccades"]
    assert math.isfinite(summary["oracle"]["learned_over_predictive_pendulum"]["median"])
    # The learning eye beats the reflex eye, and learning helps the pendulum table.
    assert summary["fixation"]["rms_px_right"]["median"] < summary["fixation"]["rms_px_left"]["median"]
    assert summary["table"]["ratio_pan_off"]["median"] < 1.0
    assert math.isfinite(summary["fixation"]["dominance_time_s"]["median"])
    # The memory (§4): classes found, reproductions played as the prototypes say.
    memory = {section: {name: stat["median"] for name, stat in values.items()}
              for section, values in metrics["memory"]["summary"].items()}
    assert memory["categorisation"]["classes"] >= 2 and memory["categorisation"]["adjusted_rand_index"] > 0.5
    assert memory["imitation"]["reproductions"] >= 1
    assert memory["recognition"]["gestures"] >= 8  # held-out gestures scored (quick)
    assert "| Held-out gestures scored per seed |" in report and "| hidden kind |" in report
    assert sum(sum(row.values()) for row in metrics["memory"]["confusion"].values()) == \
        memory["recognition"]["gestures"]
    assert memory["imitation"]["correlation_prototype_median"] > 0.9
    assert math.isfinite(memory["stability_none"]["rms_px_median"])
    assert len(metrics["memory"]["per_seed"]) == 1
    assert (out / "fig8_umatrix.png").stat().st_size > 5000
    assert "Fig 8" in report

    # Scoring from the recordings alone gives the same numbers again.
    again = subprocess.run([sys.executable, "-m", "escher.cli", "analyze", str(out)],
                           capture_output=True, text=True, timeout=300)
    assert again.returncode == 0, again.stderr
    rescored = json.loads((out / "metrics.json").read_text())["summary"]
    for section, values in summary.items():
        for name, stat in values.items():
            np.testing.assert_equal(rescored[section][name]["median"], stat["median"])
    memory_again = json.loads((out / "metrics.json").read_text())["memory"]
    assert memory_again["summary"]["categorisation"] == metrics["memory"]["summary"]["categorisation"]
    single = subprocess.run([sys.executable, "-m", "escher.cli", "analyze",
                             str(out / "seed0" / "fixation" / "run.mcap")],
                            capture_output=True, text=True, timeout=120)
    assert single.returncode == 0 and json.loads(single.stdout)["frames"] > 100


def test_analyze_of_the_committed_sample_is_repeatable():
    sample = str(Path(__file__).resolve().parents[2] / "recordings" / "sample" / "sample.mcap")
    runs = [subprocess.run([sys.executable, "-m", "escher.cli", "analyze", sample],
                           capture_output=True, text=True, timeout=120) for _ in range(2)]
    assert all(r.returncode == 0 for r in runs), runs[0].stderr
    first, second = (json.loads(r.stdout) for r in runs)
    assert first == second
    assert first["frames"] == 90 and first["residual_deg"]["right"]["rms"] > 0


def test_only_memory_reruns_the_memory_runs_alone_and_plans_them(tmp_path, monkeypatch):
    """`escher reproduce --only memory` runs each seed's memory runs and no gaze run, each
    read-only run after the training run it resumes, and writes the whole plan (memory
    included) for `escher analyze`."""
    import argparse

    from escher.services.experiment import cli, memory_stack, stack
    from escher.services.experiment.memory_plan import memory_plan

    ran = []
    monkeypatch.setattr(memory_stack, "execute_memory",
                        lambda mr, run_dir, *a, **k: ran.append(f"{run_dir.parent.name}/{mr.name}"))
    monkeypatch.setattr(stack, "execute", lambda *a, **k: pytest.fail("a gaze run was started"))
    args = argparse.Namespace(seeds=2, seed0=3, quick=True, out=str(tmp_path), only=["memory"], no_memory=False,
                              port=7447, jobs=2)
    assert cli.cmd_reproduce(args) == 0
    planned = [f"seed{s}/{mr.name}" for s in (3, 4) for mr in memory_plan(s, quick=True)]
    assert sorted(ran) == sorted(planned)
    for seed in (3, 4):
        assert ran.index(f"seed{seed}/memory_train") < min(ran.index(f"seed{seed}/{n}")
                                                           for n in ("memory_recall", "memory_none"))
    doc = json.loads((tmp_path / "plan.json").read_text())
    assert doc == json.loads(json.dumps(cli.plan_document([3, 4], quick=True, memory=True)))
    with pytest.raises(Exception, match="unknown runs"):
        cli.cmd_reproduce(argparse.Namespace(**{**vars(args), "only": ["memory_train"]}))


def test_a_run_starts_even_where_a_stale_launcher_state_names_a_live_pid(tmp_path, monkeypatch):
    """A copied report folder keeps each run's launcher state; its pid may belong to a live
    process by now. Rerunning into it must not find the stack "already up"."""
    from escher.services.experiment import stack as stack_mod

    run_dir = tmp_path / "run"
    stale = run_dir / "launcher" / "escher-h"
    stale.mkdir(parents=True)
    (stale / "launcher.pid").write_text(str(os.getpid()))  # a live pid
    seen = {}

    def fake_run(stack, folder, *, env, **kw):
        seen["state"] = sorted(p.name for p in (folder / stack_mod.LAUNCHER).glob("**/*"))
        seen["env"] = env
        (run_dir / "run.mcap").write_bytes(b"x")
        return 0

    monkeypatch.setattr(stack_mod.harness, "run", fake_run)
    monkeypatch.setenv("ESCHER_STATE_DIR", str(tmp_path / "elsewhere"))
    stack_mod.launch("r", {"name": "escher-h", "services": {}}, "{}", run_dir)
    assert seen["state"] == [], "the stale state was removed before the stack started"
    # The state folder is the stack file's (x-escher.state_dir), found from anywhere.
    assert "ESCHER_STATE_DIR" not in seen["env"]


def test_a_run_whose_plant_went_on_without_an_answer_is_not_counted(tmp_path, monkeypatch):
    """In lockstep a miss (no answer within --answer-timeout) makes a run that is not its
    seed's: it fails with the reason, as a failed run does, instead of being scored."""
    from escher.services.experiment import stack as stack_mod

    lines = {
        "plant              | 12:00:01.123 WARNING escher.plant: frame 12: no command from ['pan'] within 5.00 s":
            1,
        "plant              | 12:00:02.001 WARNING escher.plant: frame 40: no early answer from ['memory'] "
        "within 5.00 s": 1,
        "fel-pan            | 12:00:03.000 INFO    escher.fel-pan: frame 12: no command from a test line": 0,
        "plant              | pybullet build time: Jan 29 2025 23:17:20": 0,
    }
    for line, count in lines.items():
        assert stack_mod.answer_timeouts(line + "\n") == count, line
    run_dir = tmp_path / "run"

    def fake_run(stack, folder, *, log, **kw):
        (run_dir / "run.mcap").write_bytes(b"x")
        log.write_text("router is healthy\n" + "\n".join(lines) + "\n")
        return 0

    monkeypatch.setattr(stack_mod.harness, "run", fake_run)
    with pytest.raises(EscherError, match="went on 2 times without an answer"):
        stack_mod.launch("r", {"name": "escher-h", "services": {}}, "{}", run_dir)

    def clean_run(stack, folder, *, log, **kw):
        (run_dir / "run.mcap").write_bytes(b"x")
        log.write_text("router is healthy\nplant              | argv[0]=\n")
        return 0

    monkeypatch.setattr(stack_mod.harness, "run", clean_run)
    assert stack_mod.launch("r", {"name": "escher-h", "services": {}}, "{}", run_dir).name == "run.mcap"
