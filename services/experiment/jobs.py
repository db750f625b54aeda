"""Runs side by side: ``escher reproduce --jobs N`` keeps up to N runs going at once.

Every run is lockstep (the plant waits for every answer of every frame), so a run's
recording does not depend on what else the machine is doing: runs of one reproduction
may share the cores in any order and give the same results. Each run starts once the run
it resumes from is done, on a router port of its own; the ready run that has the most
simulated time behind it (itself and the runs that wait for it) goes first, so that the
longest chain (the memory's training run and its two read-only runs) does not end alone.

One slot is the plain loop of before: the runs in the plan's order, one after the other.
A run that fails or is interrupted stops the others (:func:`escher.launch.harness.stop_all`)
before the error goes on, so no process outlives the reproduction.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from concurrent.futures import FIRST_COMPLETED, Future, ThreadPoolExecutor, wait
from dataclasses import dataclass, field

from escher.launch import harness


def default_jobs() -> int:
    """Runs at once by default: half the usable cores, and at least two.

    A lockstep run keeps about 1.6 cores busy on its own (its processes wait for each other
    in turn), so a second run fills the gaps: on 2 cores, two runs at once finished a quick
    reproduction's runs in 366 s against 437 s one after the other (docs/ARCHITECTURE.md).
    Four at once on 2 cores did less: about 1.6 simulated seconds per wall second in all,
    against about 1.9 for two (memory training runs, measured by hand)."""
    return max(2, len(os.sched_getaffinity(0)) // 2)


@dataclass
class Job:
    """One run: ``start(port)`` runs it to its end (raising if it fails)."""

    key: str  # unique, e.g. "seed0/fixation"
    label: str  # for the progress line: "seed 0 fixation"
    cost: float  # simulated seconds
    start: Callable[[int], object]
    after: str | None = None  # the key of the run it resumes from


@dataclass
class Schedule:
    """Runs ``jobs`` in ``slots`` threads; ``running`` and ``done`` say how far it has got."""

    jobs: list[Job]
    slots: int = 1
    port: int | None = None  # slot k's router listens on port + k; None: a free port per run
    on_start: Callable[[int, str], None] = lambda done, label: None
    running: list[str] = field(default_factory=list)
    done: int = 0

    def __post_init__(self) -> None:
        if self.slots < 1:
            raise ValueError(f"slots must be at least 1, got {self.slots}")
        keys = {j.key for j in self.jobs}
        if len(keys) != len(self.jobs):
            raise ValueError("two jobs have the same key")
        missing = sorted({j.after for j in self.jobs if j.after is not None} - keys)
        if missing:
            raise ValueError(f"jobs wait for runs that are not planned: {missing}")

    def _priorities(self) -> dict[str, float]:
        """Each job's simulated time, plus that of the longest chain of jobs waiting for it."""
        waiting: dict[str, list[Job]] = {j.key: [] for j in self.jobs}
        for j in self.jobs:
            if j.after is not None:
                waiting[j.after].append(j)
        memo: dict[str, float] = {}

        def chain(job: Job) -> float:
            if job.key not in memo:
                memo[job.key] = job.cost + max((chain(w) for w in waiting[job.key]), default=0.0)
            return memo[job.key]

        return {j.key: chain(j) for j in self.jobs}

    def run(self) -> None:
        """Run every job; returns when all are done. On a failure, an interrupt or any
        exception, the runs in flight are stopped and waited for, then it goes on."""
        priority = self._priorities()
        pending = list(self.jobs)
        finished: set[str] = set()
        flying: dict[Future[object], tuple[Job, int, int]] = {}
        with ThreadPoolExecutor(max_workers=self.slots, thread_name_prefix="escher-run") as pool:
            try:
                while pending or flying:
                    ready = [j for j in pending if j.after is None or j.after in finished]
                    if self.slots > 1:  # (one slot: the plan's own order)
                        ready.sort(key=lambda j: -priority[j.key])
                    for job in ready[: self.slots - len(flying)]:
                        slot = min(set(range(self.slots)) - {s for _, s, _ in flying.values()})
                        port = self._port(slot, {p for _, _, p in flying.values()})
                        pending.remove(job)
                        self.running.append(job.label)
                        self.on_start(self.done, job.label)
                        flying[pool.submit(job.start, port)] = (job, slot, port)
                    if not flying:
                        raise RuntimeError("no run can start: each waits for another")  # (checked above)
                    ended, _ = wait(flying, timeout=1.0, return_when=FIRST_COMPLETED)
                    for future in ended:
                        job, _, _ = flying.pop(future)
                        future.result()  # the run's failure, if it failed
                        self.running.remove(job.label)
                        finished.add(job.key)
                        self.done += 1
            except BaseException:
                # Stop the runs in flight; a run whose thread had not yet started its
                # launcher starts it in a moment, and the next round stops it.
                while True:
                    harness.stop_all()
                    if not wait(flying, timeout=1.0).not_done:
                        break
                raise

    def _port(self, slot: int, taken: set[int]) -> int:
        if self.port is not None:
            return self.port + slot
        while True:
            port = harness.free_port()
            if port not in taken:
                return port
