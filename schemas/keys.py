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
    Prototype,
    TargetObservation,
)

ROOT = "escher"
_NAME = re.compile(r"^[A-Za-z0-9_\-]+$")

CLOCK = "clock"
JOINTS = "plant/joints"
TRUTH = "plant/truth"
CATEGORY = "memory/category"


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
)


def schema_for(relative_key: str) -> type[Message] | None:
    """The message type published on a head-relative key, if the layout names one."""
    parts = relative_key.split("/")
    for pattern, cls in KEY_SCHEMAS:
        pat = pattern.split("/")
        if len(pat) == len(parts) and all(p == "*" or p == k for p, k in zip(pat, parts)):
            return cls
    return None
