"""Vision's contract: each eye's frames in, the target's observation out."""

from escher.schemas.messages import Frame, TargetObservation
from escher.spec import Port, ServiceSpec

SPEC = ServiceSpec(
    name="vision",
    module="escher.services.vision.service",
    summary="the target's image error and flow, per eye, through the foveated lens",
    per="eye",
    whole=True,  # one process for both eyes (``vision``) or one per eye (``vision-left``)
    inputs=(Port("plant/camera/{eye}", Frame),),
    outputs=(Port("vision/{eye}/target", TargetObservation),),
)
