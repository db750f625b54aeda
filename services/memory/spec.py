"""The memory's contract: gestures in (observations and commands), categories and
prototypes out; in lockstep the plant waits for its answer every frame."""

from escher.schemas.messages import Category, JointCommand, MemoryAnswer, Prototype, TargetObservation
from escher.spec import Port, ServiceSpec

SPEC = ServiceSpec(
    name="memory",
    module="escher.services.memory.service",
    summary="the Kohonen map of tracked gestures: categories, recognition, prototype playback",
    inputs=(Port("vision/*/target", TargetObservation), Port("joint/*/command", JointCommand)),
    outputs=(Port("memory/category", Category), Port("memory/prototype/*", Prototype),
             Port("memory/answer", MemoryAnswer)),
    lockstep="memory",
    state="memory/{head}/{identity}.npz",
    check_args=("--state", "none"),
)
