"""The memory experiments (§4, Fig 8) as runs through the real stack, memory included.

Three runs per seed, in order:

- ``memory_train``: gestures of the four kinds, varied in amplitude and duration, one
  cycle each, between short blank periods (0.4–0.7 s); the memory learns (mode ``learn``), never
  reproduces. Its map and labelled patterns are the categorisation (Fig 8).
- ``memory_recall``: new gestures (another seed: held out), with blank periods long
  enough for a reproduction to play in them; the controllers resume what they learned,
  the memory resumes its map read-only (mode ``recall``) and answers every recognised
  gesture with its class's prototype. Scores recognition and imitation, and tracking
  after each discontinuity (the target vanishing and reappearing elsewhere) with memory.
- ``memory_none``: the same stimulus and starting weights without the memory: tracking
  after each discontinuity without it.

Pan is held (frozen degree of freedom): horizontal motion is carried by the vergences,
as in the paper's early stages; tilt and both vergences are adaptive, position control.
"""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

from escher.services.plant.stimuli import Gestures, Scenario

from .plan import ADAPTIVE, HELD, Joint, Run, _joints

MemoryMode = Literal["learn", "recall", "full"]


class MemoryRun(BaseModel):
    """One memory run: the gaze run it extends, and how the memory takes part."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    run: Run
    memory: MemoryMode | None = Field(description="the memory's mode; None: no memory in the stack")
    resume_memory_from: str | None = None
    lead: int = 12
    threshold: float = 0.8

    @property
    def name(self) -> str:
        return self.run.name


def memory_plan(seed: int, quick: bool = False) -> list[MemoryRun]:
    """The memory runs of one seed, in the order they must run."""
    # Quick: about 93 training gestures (kinds drawn at random: each kind about 23) and at
    # least 8 held out; full: about 155 and at least 20 held out (5.25 s each on average).
    # At 180 s (68-71 gestures) the map of quick seed 0 split the circular gestures in two
    # (5 classes) and seed 1 flagged a kind never trained as novel in 52 % of its gestures;
    # at 240 s every map of quick seeds 0-2 had the four kinds as its classes (docs/ARCHITECTURE.md).
    train_s, test_s = (240.0, 55.0) if quick else (400.0, 150.0)
    joints = _joints(HELD, ADAPTIVE, ADAPTIVE, ADAPTIVE)
    base = Gestures(cycles=(1, 1), duration_s=(1.5, 2.5), amplitude_m=(0.1, 0.25), blank_s=(0.4, 0.7))
    train = Scenario(name="gestures_train", seed=seed, duration_s=train_s + 1, stimulus=base)
    spaced = base.model_copy(update={"blank_s": (3.0, 3.5)})
    test = Scenario(name="gestures_test", seed=seed + 1000, duration_s=test_s + 1, stimulus=spaced)

    def run(name: str, scenario: Scenario, duration: float, resume: str | None) -> Run:
        return Run(name=name, experiment="memory", scenario=scenario, duration_s=duration, joints=joints,
                   resume_from=resume)

    return [
        MemoryRun(run=run("memory_train", train, train_s, None), memory="learn"),
        MemoryRun(run=run("memory_recall", test, test_s, "memory_train"), memory="recall",
                  resume_memory_from="memory_train"),
        MemoryRun(run=run("memory_none", test, test_s, "memory_train"), memory=None),
    ]


__all__ = ["MemoryRun", "memory_plan", "Joint"]
