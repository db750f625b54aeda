"""The oracle's contract: an exact (or predictive) controller for one joint, a baseline."""

from escher.schemas.messages import GroundTruth, JointCommand, JointState, TargetObservation
from escher.spec import Port, ServiceSpec

SPEC = ServiceSpec(
    name="oracle",
    module="escher.services.oracle.service",
    summary="one joint driven by the exact inverse model (a baseline, not a learner)",
    per="joint",
    inputs=(Port("plant/truth", GroundTruth), Port("plant/joints", JointState),
            Port("vision/*/target", TargetObservation)),
    outputs=(Port("joint/{joint}/command", JointCommand),),
    lockstep="joint",
)
