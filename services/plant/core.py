"""The plant's clockwork, without any transport: capture, delayed commands, stepping.

Frame k is exposed at ``t_k = k / frame_rate``. A command answering frame k takes
effect at ``t_k + delay`` (default 50 ms, the paper's acquisition-to-motor latency),
so with 30 Hz frames a command is realised two frames after the image it answers.

Capturing frame k needs physics up to ``t_k``, hence every command that applies before
``t_k``: the answers to frames up to :meth:`PlantCore.needed_before` ``(k)`` (k − 2 with
the default delay). In lockstep the plant therefore renders and publishes frame k
while the answers to frame k − 1 are still being computed: a pipeline two frames deep,
as deterministic as waiting frame by frame, since every command still applies at its
own time. In realtime the same schedule is kept on the wall clock, with commands
stamped by arrival.

The core returns schema messages and takes schema messages; the service adapter
(:mod:`.service`) moves them over the bus.
"""

from __future__ import annotations

import heapq
import itertools
import math
from typing import Literal, cast

from pydantic import BaseModel, ConfigDict, Field

from escher.schemas.messages import (
    EYES,
    Clock,
    Frame,
    GroundTruth,
    JointCommand,
    JointName,
    JointReading,
    JointState,
)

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
    frames: dict[str, Frame]


class PlantCore:
    """Frames out, commands in, on one schedule."""

    def __init__(self, driver: Driver, settings: PlantSettings | None = None) -> None:
        self.driver = driver
        self.settings = settings or PlantSettings()
        self.frame = 0  # the next frame to capture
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

    def needed_before(self, k: int) -> int:
        """The last frame whose commands must be in before frame ``k`` is captured."""
        return math.ceil(k - self.settings.delay_s * self.settings.frame_rate_hz - 1e-9) - 1

    def capture(self, wall: float) -> Capture:
        """Run to frame ``self.frame``'s time and expose it; the next capture is the next frame."""
        k = self.frame
        self.run_to(self.frame_time(k))
        t = self.driver.time
        readings = self.driver.read_joints()
        images = self.driver.grab()
        # (the driver names its joints as str; the messages validate them)
        angles = cast("dict[JointName, float]", {j: r.q for j, r in readings.items()})
        frames = {}
        for eye in EYES:
            img = images[eye]
            h, w = img.shape[:2]
            frames[eye] = Frame(
                t=t, frame=k, eye=eye, width=w, height=h, encoding="mono8", step=img.strides[0],
                joints=angles, data=img.tobytes(),
            )
        capture = Capture(
            clock=Clock(t=t, frame=k, clock=self.settings.clock, period=self.period, wall=wall),
            joints=JointState(t=t, frame=k, joints=cast("dict[JointName, JointReading]", readings)),
            frames=frames,
        )
        self.frame = k + 1
        return capture

    def truth(self) -> GroundTruth | None:
        """Ground truth of the frame captured last (the driver has not moved since); computed
        apart from :meth:`capture` so the frames can go out before it."""
        return self.driver.truth(self.frame - 1)

    def submit(self, command: JointCommand, now: float | None = None) -> bool:
        """Schedule a command. Lockstep: at its frame's time + delay; realtime: at ``now`` + delay.

        A lockstep command for a frame not yet captured, or whose time to apply has
        passed, is stale: refused and counted (returns False). The value is checked by
        the driver when applied.
        """
        if self.settings.clock == "lockstep":
            when = self.frame_time(command.frame) + self.settings.delay_s
            if command.frame >= self.frame or when < self.driver.time:
                self.stale += 1
                return False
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

    def next_due(self) -> float | None:
        """Time of the earliest pending command (realtime scheduling)."""
        return self._pending[0][0] if self._pending else None
