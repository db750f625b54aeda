"""Which visual signal drives which joint, and gathering one frame's inputs.

Each controller sees only pixels and its own encoder (DESIGN.md): pan the mean
horizontal error of the eyes that see the target, tilt their mean vertical error, each
vergence its own eye's horizontal error. The error and the target's own image motion
travel to the network with both components (the lens's gain depends on where in the
image the target is).
"""

from __future__ import annotations

from escher.schemas.messages import JointReading, JointState, TargetObservation

from .core import JointInput

JOINT_EYES: dict[str, tuple[str, ...]] = {
    "pan": ("left", "right"),
    "tilt": ("left", "right"),
    "vergence_left": ("left",),
    "vergence_right": ("right",),
}
HORIZONTAL: dict[str, bool] = {"pan": True, "tilt": False, "vergence_left": True, "vergence_right": True}


def joint_input(joint: str, frame: int, t: float, observations: dict[str, TargetObservation],
                reading: JointReading) -> JointInput:
    seen = [observations[e] for e in JOINT_EYES[joint] if e in observations and observations[e].seen]
    if not seen:
        return JointInput(frame=frame, t=t, seen=False, q=reading.q, qdot=reading.qdot,
                          horizontal=HORIZONTAL[joint])
    n = len(seen)
    error = (sum(o.error[0] for o in seen) / n, sum(o.error[1] for o in seen) / n)
    flow = (sum(o.target_flow[0] for o in seen) / n, sum(o.target_flow[1] for o in seen) / n)
    return JointInput(frame=frame, t=t, seen=True, error=error, flow=flow, q=reading.q,
                      qdot=reading.qdot, horizontal=HORIZONTAL[joint])


class FrameGather:
    """Collects, per frame, the joint state and the observations of the eyes a joint
    needs; :meth:`complete` hands a frame's inputs over once, then forgets older frames."""

    def __init__(self, joint: str) -> None:
        self.joint = joint
        self.eyes = JOINT_EYES[joint]
        self._frame = -1
        self._state: JointState | None = None
        self._obs: dict[str, TargetObservation] = {}
        self.answered = -1

    def _at(self, frame: int) -> bool:
        if frame <= self.answered or frame < self._frame:
            return False  # a late duplicate or an old frame: already answered or superseded
        if frame > self._frame:
            self._frame, self._state, self._obs = frame, None, {}
        return True

    def add_state(self, state: JointState) -> JointInput | None:
        if self._at(state.frame):
            self._state = state
        return self.complete()

    def add_observation(self, obs: TargetObservation) -> JointInput | None:
        if obs.eye in self.eyes and self._at(obs.frame):
            self._obs[obs.eye] = obs
        return self.complete()

    def complete(self) -> JointInput | None:
        if self._state is None or any(e not in self._obs for e in self.eyes) or self._frame <= self.answered:
            return None
        self.answered = self._frame
        state = self._state
        return joint_input(self.joint, state.frame, state.t, self._obs, state.joints[self.joint])
