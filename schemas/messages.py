"""Every message that crosses a Zenoh key in escher (see docs/ARCHITECTURE.md, "Keys").

Units: angles in radians, angular rates in rad/s, image positions in pixels with the
origin at the top-left pixel's centre (x right, y down), image errors and flows in
pixels and pixels per second relative to the image centre. ``t`` is the simulated (or,
on a real head, the capture) time in seconds and ``frame`` the frame index it belongs
to: a message answering frame k carries k.
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, Strict, model_validator

from escher.schemas.base import Message

JointName = Literal["pan", "tilt", "vergence_left", "vergence_right"]
EyeName = Literal["left", "right"]
JOINTS: tuple[JointName, ...] = ("pan", "tilt", "vergence_left", "vergence_right")
EYES: tuple[EyeName, ...] = ("left", "right")

ControllerMode = Literal["held", "linear", "adaptive", "fixed", "playback", "oracle"]
CommandKind = Literal["position", "velocity", "hold"]
Scalar = float | int | bool | str

# Magnitude bounds. Every float a message carries is finite and within a bound far
# beyond anything a head produces: a value past it is a fault (a corrupt payload, a
# diverged controller), refused at decoding like NaN, so that it never reaches a
# learner's weights, the recorder's time arithmetic or a joint.
MAX_TIME = 1e10  # s: ~300 years of simulated time, or a real head's Unix capture time
MAX_ANGLE = 100.0  # rad, and rad/s for joint rates (~16 turns; the joints move within ±π/2)
MAX_PIXELS = 16384.0  # px: twice the largest frame side (8192)
MAX_FLOW = 1e7  # px/s: the largest frame crossed in under a millisecond
MAX_COMMAND = 1e6  # rad or rad/s: commands (the plant clips them to each joint's range)
MAX_PLAYBACK_FRAMES = 1800  # a prototype plays at most this long: a gesture's longest (60 s at 30 Hz)
MAX_DISTANCE = 1e9  # m
MAX_MAGNITUDE = 1e12  # anything else (norms, rates, quantisation errors)


# Messages are strict (``strict=True`` in their config): a float takes a JSON number (an
# integer too), never a string ("1.5") or a boolean (true); an integer or a boolean only
# itself. The tuples opt out (``Lax``), because JSON has no tuples: they come as lists;
# their items stay strict.
Time = Field(ge=0.0, le=MAX_TIME, strict=True, description="simulated (or capture) time, s")
# (The codec refuses integers of more than 20 digits before they are converted.)
FrameIndex = Field(ge=0, strict=True, description="frame index this message belongs to")
Angle = Annotated[float, Strict(), Field(ge=-MAX_ANGLE, le=MAX_ANGLE)]
Pixel = Annotated[float, Strict(), Field(ge=-MAX_PIXELS, le=MAX_PIXELS)]
Flow = Annotated[float, Strict(), Field(ge=-MAX_FLOW, le=MAX_FLOW)]
Command = Annotated[float, Strict(), Field(ge=-MAX_COMMAND, le=MAX_COMMAND)]
Metres = Annotated[float, Strict(), Field(ge=-MAX_DISTANCE, le=MAX_DISTANCE)]
Degrees = Annotated[float, Strict(), Field(ge=-360.0, le=360.0)]
Lax = Field(strict=False)
Vec2 = Annotated[tuple[Pixel, Pixel], Lax]
FlowVec = Annotated[tuple[Flow, Flow], Lax]


class _Part(BaseModel):
    """A strict, finite sub-record of a message (it carries no schema of its own)."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, frozen=True, strict=True)


class Clock(Message):
    """The plant's clock: published once per frame, before the frame's images."""

    SCHEMA = "escher.Clock"
    VERSION = 1

    t: float = Time
    frame: int = FrameIndex
    clock: Literal["lockstep", "realtime"]
    period: float = Field(gt=0.0, le=MAX_TIME, description="frame period, s")
    wall: float = Field(ge=-MAX_TIME, le=MAX_TIME, description="wall-clock time at publication, Unix s")


class JointReading(_Part):
    q: Angle = Field(description="encoder angle, rad")
    qdot: Angle = Field(description="angular velocity, rad/s")
    held: bool = Field(False, description="held still by the watchdog (no recent command)")


class JointState(Message):
    """Proprioception: every joint's encoder reading at time ``t``."""

    SCHEMA = "escher.JointState"
    VERSION = 1

    t: float = Time
    frame: int = FrameIndex
    joints: dict[JointName, JointReading]

    @model_validator(mode="after")
    def _all_joints(self) -> "JointState":
        missing = [j for j in JOINTS if j not in self.joints]
        if missing:
            raise ValueError(f"joint state lacks {missing}; expected all of {list(JOINTS)}")
        return self


class Frame(Message):
    """One eye's foveated image. On the wire: a small JSON header and the raw pixels.

    ``data`` holds ``height * step`` bytes, row-major; it never travels as base64 JSON
    (see :mod:`escher.schemas.codec`).
    """

    SCHEMA = "escher.Frame"
    VERSION = 1

    t: float = Time
    frame: int = FrameIndex
    eye: EyeName
    width: int = Field(gt=0, le=8192)
    height: int = Field(gt=0, le=8192)
    encoding: Literal["mono8", "rgb8", "bgr8"] = "mono8"
    step: int = Field(gt=0, description="bytes per row")
    joints: dict[JointName, Angle] = Field(
        default_factory=dict, description="joint angles at exposure, rad"
    )
    data: bytes = Field(default=b"", exclude=True, repr=False)

    @property
    def channels(self) -> int:
        return 1 if self.encoding == "mono8" else 3

    @model_validator(mode="after")
    def _sizes_agree(self) -> "Frame":
        if self.step < self.width * self.channels:
            raise ValueError(
                f"step {self.step} is smaller than width*channels = {self.width * self.channels}"
            )
        if self.data and len(self.data) != self.height * self.step:
            raise ValueError(
                f"frame data has {len(self.data)} bytes, header says "
                f"{self.height} rows x {self.step} bytes = {self.height * self.step}"
            )
        return self


class EyeTruth(_Part):
    """The target as one eye really sees it (camera frame: x image right, y image down)."""

    visible: bool
    horizontal: Angle = Field(description="atan2(x, z): angle towards image right, rad")
    vertical: Angle = Field(description="atan2(y, hypot(x, z)): angle towards image down, rad")
    eccentricity: float = Field(ge=0.0, le=MAX_ANGLE, description="angle between target ray and optical axis, rad")
    distance: float = Field(ge=0.0, le=MAX_DISTANCE, description="from the camera centre, m")
    pixel: Vec2 | None = Field(None, description="projected position (x, y) px, if visible")


class GroundTruth(Message):
    """What really is where: for scoring and the oracle only, never for learning."""

    SCHEMA = "escher.GroundTruth"
    VERSION = 1

    t: float = Time
    frame: int = FrameIndex
    present: bool = Field(description="a target is in the world")
    position: Annotated[tuple[Metres, Metres, Metres], Lax] | None = Field(None, description="target, world frame, m")
    label: str | None = Field(None, description="the stimulus's hidden label (scorer only)")
    eyes: dict[EyeName, EyeTruth] = Field(default_factory=dict)
    joints: dict[JointName, Angle] = Field(default_factory=dict, description="true angles, rad")


class TargetObservation(Message):
    """Vision's answer for one eye and frame, all in pixels."""

    SCHEMA = "escher.TargetObservation"
    VERSION = 1

    t: float = Time
    frame: int = FrameIndex
    eye: EyeName
    seen: bool
    centroid: Vec2 | None = Field(None, description="target centroid (x, y), px")
    error: Vec2 = Field((0.0, 0.0), description="centroid minus image centre (x, y), px")
    target_flow: FlowVec = Field((0.0, 0.0), description="target's own image velocity, px/s")
    ego_flow: FlowVec = Field((0.0, 0.0), description="self-motion flow at the centre, px/s")
    features: int = Field(0, ge=0, description="flow features tracked")
    inlier_ratio: float = Field(0.0, ge=0.0, le=1.0)
    error_deg: Annotated[tuple[Degrees, Degrees], Lax] | None = Field(
        None, description="error in degrees: display and scoring only")

    @model_validator(mode="after")
    def _seen_has_centroid(self) -> "TargetObservation":
        if self.seen and self.centroid is None:
            raise ValueError("a seen target needs a centroid")
        return self


class JointCommand(Message):
    """One controller's command for its joint, answering frame ``frame``."""

    SCHEMA = "escher.JointCommand"
    VERSION = 1

    t: float = Time
    frame: int = FrameIndex
    joint: JointName
    kind: CommandKind = Field(description="position (rad), velocity (rad/s), or hold still")
    value: Command = 0.0
    u_fb: Command = Field(0.0, description="the reflex (CFC) part of the command")
    u_nn: Command = Field(0.0, description="the network (NNIM) part of the command")
    mode: ControllerMode = "linear"


class FelDiagnostics(Message):
    """A feedback-error-learning controller's state after a step."""

    SCHEMA = "escher.FelDiagnostics"
    VERSION = 1

    t: float = Time
    frame: int = FrameIndex
    joint: JointName
    mode: ControllerMode
    signal: Flow = Field(0.0, description="the joint's visual signal, px or px/s")
    u_fb: Command = 0.0
    u_nn: Command = 0.0
    dominance: float = Field(0.0, ge=0.0, le=1.0, description="|u_nn| / (|u_fb| + |u_nn|)")
    weight_norm: float = Field(0.0, ge=0.0, le=MAX_MAGNITUDE)
    learning_rate: float = Field(0.0, ge=0.0, le=MAX_MAGNITUDE)
    learning: bool = Field(False, description="the network was updated this frame")


class Category(Message):
    """The memory's reading of the last gesture."""

    SCHEMA = "escher.Category"
    VERSION = 1

    t: float = Time
    frame: int = FrameIndex
    gesture: int = Field(ge=0, description="index of the gesture since the memory started")
    winner: Annotated[tuple[int, int], Lax] = Field(description="best-matching unit (row, column)")
    class_id: int | None = Field(None, description="emergent class, None if unassigned")
    membership: float = Field(ge=0.0, le=1.0, description="k-NN membership probability")
    quantisation_error: float = Field(ge=0.0, le=MAX_MAGNITUDE)
    novel: bool = False
    reproduce: bool = Field(False, description="a prototype was sent in response")


class Prototype(Message):
    """A motor sequence for one joint's controller to play, from frame ``frame`` on. It
    yields to tracking (from its second frame) when the target reappears after being
    unseen, or when the joint's image error exceeds ``yield_px``."""

    SCHEMA = "escher.Prototype"
    VERSION = 2

    t: float = Time
    frame: int = FrameIndex
    joint: JointName
    class_id: int = Field(ge=0)
    kind: Literal["position", "velocity"] = "velocity"
    values: list[Command] = Field(min_length=1, max_length=MAX_PLAYBACK_FRAMES)
    frames_per_sample: int = Field(1, ge=1, le=MAX_PLAYBACK_FRAMES)
    gate_learning: bool = Field(True, description="suspend learning while it plays")
    yield_px: Annotated[float, Strict(), Field(gt=0.0, le=MAX_PIXELS)] | None = Field(
        None, description="stop playing once the joint's image error exceeds this (px); none: never")

    @model_validator(mode="after")
    def _bounded_playback(self) -> "Prototype":
        frames = len(self.values) * self.frames_per_sample
        if frames > MAX_PLAYBACK_FRAMES:
            raise ValueError(f"a prototype plays {len(self.values)} values x {self.frames_per_sample} "
                             f"frames = {frames} frames; at most {MAX_PLAYBACK_FRAMES}")
        return self


class MemoryAnswer(Message):
    """The memory's answer to one frame, a lockstep participant's (prototypes and category
    first, if the frame ended a gesture): what the plant waits for (escher.lockstep)."""

    SCHEMA = "escher.MemoryAnswer"
    VERSION = 1

    t: float = Time
    frame: int = FrameIndex
    prototypes: int = Field(0, ge=0, description="prototypes sent in answer to this frame")
    closes_next: bool = Field(False, description="the next frame may end a gesture: its answer "
                              "may carry prototypes, so wait for it before the frame after")


class ConfigRequest(Message):
    """Get or set a service's mode and parameters (the ``config`` queryable)."""

    SCHEMA = "escher.ConfigRequest"
    VERSION = 1

    op: Literal["get", "set"] = "get"
    mode: str | None = None
    params: dict[str, Scalar] = Field(default_factory=dict)


class ConfigReply(Message):
    SCHEMA = "escher.ConfigReply"
    VERSION = 1

    ok: bool
    service: str
    mode: str | None = None
    params: dict[str, Scalar] = Field(default_factory=dict)
    error: str | None = None
    dropped: dict[str, int] = Field(default_factory=dict, description="payloads dropped, per key")
    received: dict[str, int] = Field(default_factory=dict, description="payloads accepted, per key")


class Progress(Message):
    """How far a node's loop has got: the launcher's progress probe (``<service>/progress``),
    answered from the transport's thread, so it comes even when the loop is stuck."""

    SCHEMA = "escher.Progress"
    VERSION = 1

    service: str
    turns: int = Field(ge=0, description="times the node's loop has looked for work (it does "
                       "at least every 0.1 s while it spins)")
    handled: int = Field(ge=0, description="events the loop has handled")
    pending: int = Field(ge=0, description="events waiting for the loop")


MESSAGES: tuple[type[Message], ...] = (
    Clock,
    JointState,
    Frame,
    GroundTruth,
    TargetObservation,
    JointCommand,
    FelDiagnostics,
    Category,
    Prototype,
    MemoryAnswer,
    ConfigRequest,
    ConfigReply,
    Progress,
)
BY_SCHEMA: dict[str, type[Message]] = {m.SCHEMA: m for m in MESSAGES}
