"""A memory run's stack: the gaze stack of :mod:`.stack` plus the ``memory`` service."""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import TYPE_CHECKING

from .memory_plan import MemoryRun
from .stack import compose, head_files, launch, prepare

if TYPE_CHECKING:
    from .jobs import Job

STATE = "memory.npz"


def memory_command(mr: MemoryRun, state: Path) -> str:
    """The memory's command line."""
    return (f"escher run memory --mode {mr.memory} --seed {mr.run.scenario.seed} --lead {mr.lead}"
            f" --threshold {mr.threshold} --state {state}")


def compose_memory(mr: MemoryRun, run_dir: Path, port: int, head: str, checkpoints: Path) -> dict:
    """The stack file (as a dict): the gaze run's, with the memory up before the plant starts."""
    checkpoints = checkpoints.resolve()  # (services run in the stack file's folder)
    stack = compose(mr.run, run_dir, port, head, checkpoints)
    if mr.memory is None:
        return stack
    services = stack["services"]
    vision = services["vision"]
    services["memory"] = {**vision, "command": memory_command(mr, checkpoints / STATE)}
    services["plant"]["depends_on"]["memory"] = {"condition": "service_healthy"}
    return stack


def execute_memory(mr: MemoryRun, run_dir: Path, port: int, head: str, checkpoints: Path,
                   resume: Path | None = None, timeout: float = 1800.0) -> Path:
    """Run one memory run to completion; returns the recording. Raises EscherError on failure.

    ``resume`` is the checkpoint folder of the run to start from: its controllers'
    weights always, its memory state if the run resumes the memory.
    """
    prepare(checkpoints, resume)
    prepare(checkpoints, resume if mr.resume_memory_from else None, (STATE,))
    stack = compose_memory(mr, run_dir, port, head, checkpoints)
    recording = launch(mr.name, stack, mr.run.scenario.model_dump_json(indent=2), run_dir, timeout,
                       head_files(mr.run))
    if mr.memory is not None and (checkpoints / STATE).is_file():
        shutil.copy2(checkpoints / STATE, run_dir / STATE)
    return recording


def memory_jobs(out: Path, seed: int, runs: list[MemoryRun]) -> list[Job]:
    """Memory runs of ``seed`` as :class:`.jobs.Job`, into ``out/seed<seed>/<run>/``: each
    after the run it resumes (``escher reproduce`` and ``escher stability --jobs``)."""
    from .jobs import Job

    ck = out / f"seed{seed}" / "checkpoints"

    def job(mr: MemoryRun) -> Job:
        def start(port: int) -> object:
            resume = ck / mr.run.resume_from if mr.run.resume_from else None
            return execute_memory(mr, out / f"seed{seed}" / mr.name, port,
                                  f"s{seed}-{mr.name.replace('_', '-')}", ck / mr.name, resume=resume)

        return Job(f"{seed}/{mr.name}", f"seed {seed} {mr.name}", mr.run.duration_s, start,
                   f"{seed}/{mr.run.resume_from}" if mr.run.resume_from else None)

    return [job(mr) for mr in runs]
