"""Which visual signal drives which joint, and gathering one frame's inputs.

Each controller sees only pixels and its own encoder (DESIGN.md): pan the mean
horizontal error of the eyes that see the target, tilt their mean vertical error, each
vergence its own eye's horizontal error. The error and the target's own image motion
travel to the network with both components (the lens's gain depends on where in the
image the target is).
"""

from __future__ import annotations

from escher.lockstep import FrameAssembler
from escher.schemas.messages import JointName, JointReading, JointState, TargetObservation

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
    """Per frame, the joint state and the observations of the eyes this joint needs;
    each ``add_*`` returns the frame's :class:`JointInput` once all have arrived."""

    def __init__(self, joint: JointName) -> None:
        self.joint = joint
        self.eyes = JOINT_EYES[joint]
        self._frames = FrameAssembler(("state", *self.eyes))

    def counts(self) -> dict[str, int]:
        """What the frame assembler refused or gave up (for the config reply)."""
        f = self._frames
        return {"parts_out_of_window": f.out_of_window, "frames_discarded": f.discarded,
                "frame_jumps": f.jumps, "frame_restarts": f.restarts}

    def add_state(self, state: JointState) -> JointInput | None:
        return self._input(self._frames.add(state.frame, "state", state))

    def add_observation(self, obs: TargetObservation) -> JointInput | None:
        return self._input(self._frames.add(obs.frame, obs.eye, obs))

    def _input(self, parts: dict[str, object] | None) -> JointInput | None:
        if parts is None:
            return None
        state = parts["state"]
        assert isinstance(state, JointState)
        observations = {e: parts[e] for e in self.eyes}
        return joint_input(self.joint, state.frame, state.t, observations, state.joints[self.joint])  # type: ignore[arg-type]
