"""The key layout: every key of one head lives under ``<root>/<head>/``.

``root`` is ``escher`` unless a deployment says otherwise; several heads (or several
test runs) share one Zenoh network without crosstalk by using different head names.
Functions return keys *relative to the head* unless they say otherwise; a
:class:`escher.node.Node` prefixes them.
"""

from __future__ import annotations

import re

from escher.schemas.base import Message
from escher.schemas.messages import (
    Category,
    Clock,
    FelDiagnostics,
    Frame,
    GroundTruth,
    JointCommand,
    JointState,
    MemoryAnswer,
    Prototype,
    TargetObservation,
)

ROOT = "escher"
DEFAULT_HEAD = "head"  # a node's head when neither --head nor ESCHER_HEAD names one
_NAME = re.compile(r"^[A-Za-z0-9_\-]+$")

CLOCK = "clock"
JOINTS = "plant/joints"
TRUTH = "plant/truth"
CATEGORY = "memory/category"
MEMORY_ANSWER = "memory/answer"

# Samples a publisher keeps per key for late subscribers (a restarted recorder): 33 s of a
# 30 Hz stream, about 2 s of a lockstep run at 16x. Camera frames are not kept (230 KB each).
HISTORY = 1000


def check_name(name: str, what: str = "name") -> str:
    """A head or service name: one key chunk without wildcards or separators."""
    if not _NAME.match(name or ""):
        raise ValueError(f"{what} {name!r} must be letters, digits, '_' or '-' (one key chunk)")
    return name


def camera(eye: str) -> str:
    return f"plant/camera/{eye}"


def target(eye: str) -> str:
    return f"vision/{eye}/target"


def command(joint: str) -> str:
    return f"joint/{joint}/command"


def diagnostics(joint: str) -> str:
    return f"joint/{joint}/diagnostics"


def prototype(joint: str) -> str:
    return f"memory/prototype/{joint}"


def config(service: str) -> str:
    return f"{service}/config"


def config_set(service: str) -> str:
    """Where config changes go: apart from gets, so access control can refuse them alone."""
    return f"{service}/config/set"


def progress(service: str) -> str:
    """Where a node answers how far its loop has got (the launcher's progress probe)."""
    return f"{service}/progress"


def alive(service: str) -> str:
    return f"alive/{service}"


def head_prefix(head: str, root: str = ROOT) -> str:
    return f"{root}/{check_name(head, 'head')}"


# Which schema travels on which key (relative to the head); '*' is one chunk.
KEY_SCHEMAS: tuple[tuple[str, type[Message]], ...] = (
    (CLOCK, Clock),
    (JOINTS, JointState),
    ("plant/camera/*", Frame),
    (TRUTH, GroundTruth),
    ("vision/*/target", TargetObservation),
    ("joint/*/command", JointCommand),
    ("joint/*/diagnostics", FelDiagnostics),
    (CATEGORY, Category),
    ("memory/prototype/*", Prototype),
    (MEMORY_ANSWER, MemoryAnswer),
)


# Keys whose wildcard chunk names an eye or a joint that the payload names too.
KEY_FIELDS: tuple[tuple[str, str], ...] = (
    ("plant/camera/*", "eye"),
    ("vision/*/target", "eye"),
    ("joint/*/command", "joint"),
    ("joint/*/diagnostics", "joint"),
    ("memory/prototype/*", "joint"),
)


def _chunks(pattern: str, relative_key: str) -> list[str] | None:
    """The chunks of ``relative_key`` that match the pattern's ``*``s, or None if it does not match."""
    pat, parts = pattern.split("/"), relative_key.split("/")
    if len(pat) != len(parts) or not all(p == "*" or p == k for p, k in zip(pat, parts, strict=True)):
        return None
    return [k for p, k in zip(pat, parts, strict=True) if p == "*"]


def schema_for(relative_key: str) -> type[Message] | None:
    """The message type published on a head-relative key, if the layout names one."""
    for pattern, cls in KEY_SCHEMAS:
        if _chunks(pattern, relative_key) is not None:
            return cls
    return None


def disagreement(relative_key: str, message: Message) -> str | None:
    """Why ``message`` does not belong on ``relative_key`` (its eye or joint is another
    one's), or None if it does. A right-eye frame on ``plant/camera/left``, or a command
    for tilt on ``joint/pan/command``, is refused like any malformed payload."""
    for pattern, name in KEY_FIELDS:
        chunks = _chunks(pattern, relative_key)
        if chunks is None:
            continue
        value = getattr(message, name, None)
        if value is not None and value != chunks[0]:
            return f"payload is for {name} {value!r}, key {relative_key} is for {chunks[0]!r}"
        return None
    return None
