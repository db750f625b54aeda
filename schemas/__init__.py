"""escher's messages: pydantic models, their wire codec and the key layout."""

from escher.schemas.base import Message
from escher.schemas.codec import decode, decode_any, encode
from escher.schemas.messages import (
    BY_SCHEMA,
    EYES,
    JOINTS,
    MESSAGES,
    Category,
    Clock,
    ConfigReply,
    ConfigRequest,
    EyeTruth,
    FelDiagnostics,
    Frame,
    GroundTruth,
    JointCommand,
    JointReading,
    JointState,
    MemoryAnswer,
    Prototype,
    TargetObservation,
)

__all__ = [
    "BY_SCHEMA", "EYES", "JOINTS", "MESSAGES", "Category", "Clock", "ConfigReply",
    "ConfigRequest", "EyeTruth", "FelDiagnostics", "Frame", "GroundTruth", "JointCommand",
    "JointReading", "JointState", "MemoryAnswer", "Message", "Prototype", "TargetObservation", "decode",
    "decode_any", "encode",
]
