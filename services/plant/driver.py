"""The driver seam: what the plant service needs from a head, simulated or real.

The plant service (clock, lockstep barrier, messages) talks only to a :class:`Driver`.
:class:`SimDriver` is the PyBullet head with the foveated renderer and the scripted
stimuli; a driver for a real ESCHeR-like head implements the same few methods and
nothing else changes — vision, controllers and memory never see the driver.

What a real driver must provide:

- ``joints`` and ``limits()``: the four joint names and their ranges and speed limits;
- ``read_joints()``: encoder angle and velocity per joint (rad, rad/s), and whether the
  servo holds the joint because its commands stopped (the watchdog);
- ``command(joint, kind, value)``: a position (rad) or velocity (rad/s) command, clipped
  to the joint's limits, refused (``ValueError``) when non-finite; the servo must reach a
  position command by the next frame (intermediate velocity control, paper note 2);
- ``grab()``: one mono8 image per eye, exposed at the current time, as seen through the
  lens (a real head's lens is the optics themselves);
- ``time`` and ``advance_to(t)``: the driver's clock (sim time, or the capture clock of a
  real head) and a way to let it run to ``t`` (a real head just waits);
- ``truth()``: ground truth for scoring, or ``None`` when unknown (always, on a real head).
"""

from __future__ import annotations

import math
from typing import Protocol, cast

import numpy as np

from escher.schemas.messages import EyeName, GroundTruth, JointName, JointReading
from escher.schemas.messages import EyeTruth as EyeTruthMsg
from escher.services.optics.description import resolve_head
from escher.services.optics.kinematics import EYES, JOINTS, HeadConfig, JointLimits
from escher.services.optics.lens import LensModel
from escher.services.optics.render import RenderConfig, Renderer, TargetSpec
from escher.services.optics.truth import eye_truth

from .head import Head
from .stimuli import Scenario, Stimulus, make_stimulus


class Driver(Protocol):
    joints: tuple[str, ...]

    @property
    def time(self) -> float: ...

    def limits(self) -> dict[str, JointLimits]: ...

    def read_joints(self) -> dict[str, JointReading]: ...

    def command(self, joint: str, kind: str, value: float) -> float: ...

    def grab(self) -> dict[str, np.ndarray]: ...

    def advance_to(self, t: float) -> None: ...

    def truth(self, frame: int) -> GroundTruth | None: ...

    def close(self) -> None: ...


class SimDriver:
    """The simulated head: PyBullet joints, the foveated renderer, a scripted stimulus.

    ``head`` and ``lens`` default to the scenario's head description if it names one,
    else to ESCHeR's (the code's defaults).
    """

    joints = JOINTS

    def __init__(
        self,
        scenario: Scenario,
        head: HeadConfig | None = None,
        lens: LensModel | None = None,
        render: RenderConfig | None = None,
    ) -> None:
        self.scenario = scenario
        if head is None and lens is None and scenario.head is not None:
            described = resolve_head(scenario.head)  # the scenario's head, unless one is given
            head, lens = described.head, described.lens
        self.lens = lens or LensModel()
        self.head = Head(head)
        self.renderer = Renderer(self.lens, render)
        self.stimulus: Stimulus = make_stimulus(scenario, self.head.client)
        self._targets: list[TargetSpec] = []

    @property
    def time(self) -> float:
        return self.head.time

    def limits(self) -> dict[str, JointLimits]:
        return dict(self.head.config.limits)

    def read_joints(self) -> dict[str, JointReading]:
        return {
            j: JointReading(q=r.q, qdot=r.qdot, held=r.held)
            for j, r in self.head.joint_state().items()
        }

    def command(self, joint: str, kind: str, value: float) -> float:
        return self.head.command(joint, kind, value)  # type: ignore[arg-type]

    def _gaze(self) -> tuple[np.ndarray, np.ndarray]:
        """Cyclopean gaze: the midpoint of the eyes and their mean optical axis."""
        poses = [self.head.eye_pose(e) for e in EYES]
        origin = sum(p.position for p in poses) / len(poses)
        axis = sum(p.rotation[:, 2] for p in poses)
        return cast(np.ndarray, origin), cast(np.ndarray, axis / np.linalg.norm(axis))  # (sums of arrays)

    def grab(self) -> dict[str, np.ndarray]:
        self._targets = self.stimulus.targets(self.time, self._gaze())
        return self.renderer.render_eyes(self.head, self._targets)

    def advance_to(self, t: float) -> None:
        self.head.step_to(t)

    def truth(self, frame: int) -> GroundTruth:
        """Truth of the last grabbed frame's first target (what the scorer follows)."""
        q = self.head.positions()
        eyes: dict[str, EyeTruthMsg] = {}
        position = None
        if self._targets:
            point = np.asarray(self._targets[0].position, float)
            position = cast("tuple[float, float, float]", tuple(float(x) for x in point))  # a point in space
            for eye in EYES:
                pose = self.head.eye_pose(eye)
                tr = eye_truth(self.lens, pose.position, pose.rotation, point)
                eyes[eye] = EyeTruthMsg(
                    visible=tr.visible,
                    horizontal=math.radians(tr.horizontal_deg),
                    vertical=math.radians(tr.vertical_deg),
                    eccentricity=math.radians(tr.theta_deg),
                    distance=tr.distance,
                    pixel=(tr.u, tr.v) if tr.visible else None,
                )
        # (the head names its joints and eyes as str; the message validates them)
        return GroundTruth(
            t=self.time, frame=frame, present=bool(self._targets), position=position,
            label=self.stimulus.label(self.time), eyes=cast("dict[EyeName, EyeTruthMsg]", eyes),
            joints=cast("dict[JointName, float]", q),
        )

    def close(self) -> None:
        self.head.close()
