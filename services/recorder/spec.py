"""The recorder's contract: whatever keys it is told (every sample) in, an MCAP file out."""

from escher.schemas.base import Message
from escher.spec import Port, ServiceSpec

SPEC = ServiceSpec(
    name="recorder",
    module="escher.services.recorder.service",
    summary="every sample on its keys to rotating MCAP files, with the schemas",
    inputs=(Port("**", Message),),
    name_flag="--name",
    check_args=("-o", "{tmp}/check.mcap"),
)
