"""A memory run's stack: the gaze stack of :mod:`.stack` plus the ``memory`` service."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import yaml

from escher.errors import EscherError
from escher.services import SERVICES

from .memory_plan import MemoryRun
from .stack import compose

STATE = "memory.npz"


def memory_command(mr: MemoryRun, state: Path) -> str:
    """The memory's command line (``escher run memory`` once it is a listed service)."""
    run = "escher run memory" if "memory" in SERVICES else f"{sys.executable} -m escher.services.memory"
    return (f"{run} --mode {mr.memory} --seed {mr.run.scenario.seed} --lead {mr.lead}"
            f" --threshold {mr.threshold} --state {state}")


def compose_memory(mr: MemoryRun, run_dir: Path, port: int, head: str, checkpoints: Path) -> dict:
    """The stack file (as a dict): the gaze run's, with the memory up before the plant starts."""
    stack = compose(mr.run, run_dir, port, head, checkpoints)
    if mr.memory is None:
        return stack
    services = stack["services"]
    vision = services["vision"]
    services["memory"] = {**vision, "command": memory_command(mr, checkpoints / STATE),
                          "x-escher": {"liveliness": f"escher/{head}/alive/memory"}}
    services["plant"]["depends_on"]["memory"] = {"condition": "service_healthy"}
    return stack


def execute_memory(mr: MemoryRun, run_dir: Path, port: int, head: str, checkpoints: Path,
                   resume: Path | None = None, timeout: float = 1800.0) -> Path:
    """Run one memory run to completion; returns the recording. Raises EscherError on failure.

    ``resume`` is the checkpoint folder of the run to start from: its controllers'
    weights always, its memory state if the run resumes the memory.
    """
    run_dir.mkdir(parents=True, exist_ok=True)
    checkpoints.mkdir(parents=True, exist_ok=True)
    for old in [*checkpoints.glob("fel-*.npz"), checkpoints / STATE]:
        old.unlink(missing_ok=True)
    if resume is not None:
        for saved in resume.glob("fel-*.npz"):
            shutil.copy2(saved, checkpoints / saved.name)
        if mr.resume_memory_from and (resume / STATE).is_file():
            shutil.copy2(resume / STATE, checkpoints / STATE)
    (run_dir / "scenario.json").write_text(mr.run.scenario.model_dump_json(indent=2))
    stack = run_dir / "stack.yaml"
    stack.write_text(yaml.safe_dump(compose_memory(mr, run_dir, port, head, checkpoints), sort_keys=False))
    recording = run_dir / "run.mcap"
    recording.unlink(missing_ok=True)
    env = {**os.environ, "ESCHER_STATE_DIR": str(run_dir / "launcher")}
    with open(run_dir / "stack.log", "w") as log:
        done = subprocess.run(
            [sys.executable, "-m", "escher.cli", "up", str(stack), "--exit-code-from", "plant"],
            env=env, stdout=log, stderr=subprocess.STDOUT, timeout=timeout, check=False,
        )
    if done.returncode != 0 or not recording.is_file():
        tail = (run_dir / "stack.log").read_text(errors="replace").splitlines()[-15:]
        raise EscherError(f"run {mr.name} failed (exit {done.returncode}); see {run_dir / 'stack.log'}:\n"
                          + "\n".join(tail))
    if mr.memory is not None and (checkpoints / STATE).is_file():
        shutil.copy2(checkpoints / STATE, run_dir / STATE)
    return recording
