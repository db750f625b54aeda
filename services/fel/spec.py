"""A joint's FEL controller's contract: its eyes' observations and its own joint in, its
command out; the plant waits for it every frame."""

from escher.schemas.messages import FelDiagnostics, JointCommand, JointState, Prototype, TargetObservation
from escher.spec import Port, ServiceSpec

SPEC = ServiceSpec(
    name="fel",
    module="escher.services.fel.service",
    summary="one joint's feedback-error-learning controller (reflex plus learned inverse model)",
    per="joint",
    inputs=(Port("plant/joints", JointState), Port("vision/*/target", TargetObservation),
            Port("memory/prototype/{joint}", Prototype)),
    outputs=(Port("joint/{joint}/command", JointCommand), Port("joint/{joint}/diagnostics", FelDiagnostics)),
    lockstep="joint",
    state="checkpoints/{head}/{identity}.npz",
    check_args=("--checkpoint", "none"),
)
