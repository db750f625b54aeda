"""One run as a stack file, started by the launcher: the real multi-process head.

The stack is the default head's (router, plant in lockstep, vision, one controller
process per joint) plus a recorder that writes what scoring needs (everything but the
camera images) to ``run.mcap``. A run whose scenario names a head description gets it
as ``head.json`` in its folder, read by the plant, vision (unless the run names its own
datasheet, ``datasheet.json``) and the oracles (``--head-file``); a run on ESCHeR's head
gets neither file nor flag. The plant waits for the recorder and for all four
controllers, runs the scenario for the run's duration and exits; ``--exit-code-from
plant`` then stops the stack.
"""

from __future__ import annotations

import math
import os
import re
import shutil
import signal
import subprocess
from pathlib import Path

from escher.errors import EscherError
from escher.launch import harness
from escher.schemas.messages import JOINTS
from escher.services.optics.description import resolve_head
from escher.spec import REGISTRY

from .plan import Run, joint_seed

LAUNCHER = "launcher"  # a run's launcher state folder, beside its stack file
RECORDED = ("clock", "plant/joints", "plant/truth", "vision/**", "joint/**", "memory/**")


def head_files(run: Run) -> dict[str, str]:
    """The head description files (name: JSON) a run's stack reads: none on ESCHeR's head."""
    files = {}
    if run.scenario.head is not None:
        files["head.json"] = resolve_head(run.scenario.head).model_dump_json(indent=2)
    if run.datasheet is not None:
        files["datasheet.json"] = resolve_head(run.datasheet).model_dump_json(indent=2)
    return files


def _head_flags(run: Run, run_dir: Path) -> dict[str, str]:
    """`` --head-file FILE`` per reader (plant, vision, oracle), or "" for ESCHeR's head."""
    real = f" --head-file {run_dir / 'head.json'}" if run.scenario.head is not None else ""
    seen = f" --head-file {run_dir / 'datasheet.json'}" if run.datasheet is not None else real
    return {"plant": real, "vision": seen, "oracle": real}


def _fel_command(run: Run, joint: str, checkpoint: Path, fps: float, head_flag: str = "") -> str:
    spec = run.joints[joint]
    if spec.kind == "oracle":
        predict = " --predict acceleration" if spec.mode == "predictive" else ""
        return f"escher run oracle --joint {joint} --input vision{predict}{head_flag}"
    mode, changes = spec.mode, []
    if spec.release_s is not None:
        changes.append(f"{mode}@{int(math.ceil(spec.release_s * fps))}")
        mode = "held"
    if spec.fixed_from_s is not None:
        changes.append(f"fixed@{int(math.ceil(spec.fixed_from_s * fps))}")
    for start, end in spec.holds:
        changes += [f"held@{int(math.ceil(start * fps))}", f"{spec.mode}@{int(math.ceil(end * fps))}"]
    schedule = f" --schedule {','.join(changes)}" if changes else ""
    learner = f" --learner {run.learner}" if run.learner != "paper" else ""  # paper: the default
    if run.credit_once and run.learner == "radial":
        learner += " --credit-once"
    return (f"escher run fel --joint {joint} --mode {mode} --control {spec.control}"
            f" --seed {joint_seed(run.scenario.seed, joint)} --checkpoint {checkpoint}{schedule}{learner}")


def controller_name(run: Run, joint: str) -> str:
    """The process that controls ``joint`` in ``run``: its spec's identity (``fel-tilt``)."""
    return REGISTRY.get(run.joints[joint].kind).identity(joint)


def compose(run: Run, run_dir: Path, port: int, head: str, checkpoints: Path, fps: float = 30.0) -> dict:
    """The stack file (as a dict) for ``run``. Its paths are absolute: the launcher runs
    each service in the stack file's folder, not in the caller's."""
    run_dir, checkpoints = run_dir.resolve(), checkpoints.resolve()
    endpoint = f"tcp/127.0.0.1:{port}"
    env = {"ESCHER_CONNECT": endpoint, "ESCHER_HEAD": head, "ESCHER_LOG_LEVEL": "WARNING"}

    def service(command: str, **extra: object) -> dict:
        # (healthy when its alive/<identity> token is present: the launcher's default)
        body: dict[str, object] = {"command": command, "environment": env, "restart": "no",
                "depends_on": {"router": {"condition": "service_healthy"}}}
        body.update(extra)
        return body

    heads = _head_flags(run, run_dir)
    controllers = {}
    for joint in JOINTS:
        controllers[controller_name(run, joint)] = service(
            _fel_command(run, joint, checkpoints / f"fel-{joint}.npz", fps, heads["oracle"]))
    keys = " ".join(f"escher/{head}/{k}" for k in RECORDED)
    services = {
        "router": {"command": f"escher router --listen {endpoint} --head {head}",
                   "environment": {"ESCHER_LOG_LEVEL": "WARNING"}, "restart": "no"},
        "recorder": service(f"escher run recorder -o {run_dir / 'run.mcap'} --keys {keys}"),
        "vision": service(f"escher run vision{heads['vision']}"),
        **controllers,
        "plant": service(
            f"escher run plant --scenario {run_dir / 'scenario.json'} --duration {run.duration_s}"
            f" --participants 4 --answer-timeout 5{heads['plant']}",
            depends_on={name: {"condition": "service_healthy"}
                        for name in ("router", "recorder", "vision", *controllers)},
        ),
    }
    # The launcher's state and the services' logs stay in the run's folder (LAUNCHER), so
    # `escher ps|logs|down <run>/stack.yaml` finds them from anywhere.
    return {"name": f"escher-{head}", "x-escher": {"connect": [endpoint], "state_dir": LAUNCHER},
            "services": services}


def prepare(checkpoints: Path, resume: Path | None, names: tuple[str, ...] = ("fel-*.npz",)) -> None:
    """Empty a run's checkpoint folder, then copy in the learned state it resumes from."""
    checkpoints.mkdir(parents=True, exist_ok=True)
    for pattern in names:
        for old in checkpoints.glob(pattern):
            old.unlink()
        if resume is not None:
            for saved in resume.glob(pattern):
                shutil.copy2(saved, checkpoints / saved.name)


# The plant's warning when it went on without a participant's answer (lockstep's
# --answer-timeout, a "miss"; escher.lockstep.Barrier), as the launcher's log shows it.
_MISS = re.compile(r"^plant\s*\|.*\bframe \d+: no (?:command|early answer) from ", re.MULTILINE)


def answer_timeouts(log_text: str) -> int:
    """How many times a run's plant went on without an answer (from its stack's log)."""
    return len(_MISS.findall(log_text))


class RunInterrupted(EscherError):
    """A run was stopped before its end (by a signal, to its launcher or to us): it is not
    done, and nothing may be scored from it."""


def launch(name: str, stack: dict, scenario_json: str, run_dir: Path, timeout: float = 1800.0,
           files: dict[str, str] | None = None) -> Path:
    """Write the run's files (the scenario, and ``files``: name to text) and run its stack to
    completion; returns the recording.

    Raises EscherError (with the end of the stack's log) if the stack fails, RunInterrupted
    if its launcher was stopped by a signal; a KeyboardInterrupt goes on once the stack is
    stopped (:func:`escher.launch.harness.run`)."""
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / "scenario.json").write_text(scenario_json)
    for file_name, text in (files or {}).items():
        (run_dir / file_name).write_text(text)
    recording = run_dir / "run.mcap"
    recording.unlink(missing_ok=True)
    # A launcher state left in the folder is stale (runs are one after the other, each to
    # its end): in a copied report folder its pid may be another process's by now, and the
    # launcher would refuse to start the stack as "already up".
    shutil.rmtree(run_dir / LAUNCHER, ignore_errors=True)
    # The state folder is the stack file's (x-escher.state_dir), not the caller's.
    env = {k: v for k, v in os.environ.items() if k != "ESCHER_STATE_DIR"}
    try:
        code = harness.run(stack, run_dir, exit_code_from="plant", log=run_dir / "stack.log",
                           env=env, timeout=timeout)
    except subprocess.TimeoutExpired as exc:
        raise EscherError(f"run {name} did not end within {timeout:.0f} s; its stack is stopped "
                          f"(see {run_dir / 'stack.log'})") from exc
    if code > 128 and code - 128 in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        raise RunInterrupted(f"run {name} was stopped by {signal.Signals(code - 128).name} "
                             "before its end; it is not counted")
    log = run_dir / "stack.log"
    log_text = log.read_text(errors="replace") if log.is_file() else ""
    if code != 0 or not recording.is_file():
        tail = log_text.splitlines()[-15:]
        raise EscherError(f"run {name} failed (exit {code}); see {log}:\n"
                          + "\n".join(tail))
    # A lockstep run whose plant went on without an answer is not its seed's run: what
    # came after the miss differs from a run that waited. It is not counted.
    misses = answer_timeouts(log_text)
    if misses:
        raise EscherError(f"run {name}: the plant went on {misses} times without an answer it waited for "
                          f"(no answer within the answer timeout), so it is not the lockstep run of its seed "
                          f"and is not counted; see {log} (a machine too busy for the run?)")
    return recording


def execute(run: Run, run_dir: Path, port: int, head: str, checkpoints: Path,
            resume: Path | None = None, timeout: float = 1800.0) -> Path:
    """Run one gaze run to completion; returns the recording."""
    prepare(checkpoints, resume)
    stack = compose(run, run_dir, port, head, checkpoints)
    return launch(run.name, stack, run.scenario.model_dump_json(indent=2), run_dir, timeout, head_files(run))
