"""The live view's contract: it only reads (``escher view`` starts it)."""

from escher.schemas.messages import FelDiagnostics, Frame, TargetObservation
from escher.spec import Port, ServiceSpec

SPEC = ServiceSpec(
    name="view",
    module=None,
    summary="the head live in Foxglove, or as PNG plots",
    inputs=(Port("plant/camera/*", Frame, every=False), Port("vision/*/target", TargetObservation),
            Port("joint/*/diagnostics", FelDiagnostics)),
)
