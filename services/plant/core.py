"""The plant's clockwork, without any transport: capture, delayed commands, stepping.

Frame k is exposed at ``t_k = k / frame_rate``. A command answering frame k takes
effect at ``t_k + delay`` (default 50 ms, the paper's acquisition-to-motor latency),
so with 30 Hz frames a command is realised two frames after the image it answers.
In lockstep the plant publishes frame k, waits for its answers, then advances physics
to ``t_{k+1}``, applying each pending command at its own time on the way. In realtime
the same schedule is kept on the wall clock, with commands stamped by arrival.

The core returns schema messages and takes schema messages; the service adapter
(:mod:`.service`) moves them over the bus.
"""

from __future__ import annotations

import heapq
import itertools
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

from escher.schemas.messages import EYES, Clock, Frame, GroundTruth, JointCommand, JointState

from .driver import Driver

ClockMode = Literal["lockstep", "realtime"]


class PlantSettings(BaseModel):
    """Timing of the plant (see the module docstring)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    clock: ClockMode = "lockstep"
    frame_rate_hz: float = Field(30.0, gt=0, le=1000)
    delay_s: float = Field(0.05, ge=0, le=1.0, description="capture to command applied")
    answer_timeout_s: float = Field(1.0, gt=0, description="lockstep: wall s to wait for a frame's commands")


class Capture(BaseModel):
    """Everything published for one frame, in publication order."""

    model_config = ConfigDict(arbitrary_types_allowed=True)

    clock: Clock
    joints: JointState
    truth: GroundTruth | None
    frames: dict[str, Frame]


class PlantCore:
    """Frames out, commands in, on one schedule."""

    def __init__(self, driver: Driver, settings: PlantSettings | None = None) -> None:
        self.driver = driver
        self.settings = settings or PlantSettings()
        self.frame = 0
        self._pending: list[tuple[float, int, JointCommand]] = []
        self._order = itertools.count()
        self.applied = 0
        self.stale = 0
        self.refused: list[str] = []  # reasons, newest last (bounded)

    @property
    def period(self) -> float:
        return 1.0 / self.settings.frame_rate_hz

    def frame_time(self, k: int) -> float:
        return k * self.period

    def capture(self, wall: float) -> Capture:
        """Expose frame ``self.frame`` at the driver's current time."""
        t = self.driver.time
        k = self.frame
        readings = self.driver.read_joints()
        images = self.driver.grab()
        angles = {j: r.q for j, r in readings.items()}
        frames = {}
        for eye in EYES:
            img = images[eye]
            h, w = img.shape[:2]
            frames[eye] = Frame(
                t=t, frame=k, eye=eye, width=w, height=h, encoding="mono8", step=img.strides[0],
                joints=angles, data=img.tobytes(),
            )
        return Capture(
            clock=Clock(t=t, frame=k, clock=self.settings.clock, period=self.period, wall=wall),
            joints=JointState(t=t, frame=k, joints=readings),
            truth=self.driver.truth(k),
            frames=frames,
        )

    def submit(self, command: JointCommand, now: float | None = None) -> bool:
        """Schedule a command. Lockstep: at its frame's time + delay; realtime: at ``now`` + delay.

        A lockstep command for another frame than the current one is stale: refused and
        counted (returns False). The value is checked by the driver when applied.
        """
        if self.settings.clock == "lockstep":
            if command.frame != self.frame:
                self.stale += 1
                return False
            when = self.frame_time(command.frame) + self.settings.delay_s
        else:
            when = (self.driver.time if now is None else now) + self.settings.delay_s
        heapq.heappush(self._pending, (when, next(self._order), command))
        return True

    def _apply(self, command: JointCommand) -> None:
        try:
            if command.kind == "hold":
                self.driver.command(command.joint, "velocity", 0.0)
            else:
                self.driver.command(command.joint, command.kind, command.value)
        except ValueError as exc:  # the driver refuses (e.g. a joint this head lacks)
            self.refused = [*self.refused[-99:], f"frame {command.frame} {command.joint}: {exc}"]
            return
        self.applied += 1

    def run_to(self, t: float) -> None:
        """Advance the driver to ``t``, applying each pending command due by then at its time."""
        while self._pending and self._pending[0][0] <= t:
            when, _, command = heapq.heappop(self._pending)
            self.driver.advance_to(max(when, self.driver.time))
            self._apply(command)
        self.driver.advance_to(t)

    def advance(self) -> None:
        """Lockstep: run to the next frame's time and make it current."""
        self.frame += 1
        self.run_to(self.frame_time(self.frame))

    def next_due(self) -> float | None:
        """Time of the earliest pending command (realtime scheduling)."""
        return self._pending[0][0] if self._pending else None
