"""The plant's contract: the head (simulated or real), its clock and its cameras."""

from escher.schemas.messages import Clock, Frame, GroundTruth, JointCommand, JointState, MemoryAnswer
from escher.spec import Port, ServiceSpec

SPEC = ServiceSpec(
    name="plant",
    module="escher.services.plant.service",
    summary="the head: joints, cameras and the frame clock (lockstep or realtime)",
    inputs=(Port("joint/*/command", JointCommand), Port("memory/answer", MemoryAnswer)),
    outputs=(Port("clock", Clock), Port("plant/joints", JointState), Port("plant/truth", GroundTruth),
             Port("plant/camera/*", Frame)),
    check_args=("--frames", "3", "--participants", "0"),
)
