"""The lockstep barrier: which controllers must answer a frame, and have they?

A service that commands a joint declares, besides its ``alive/<service>`` token, a
*participant* token ``lockstep/<joint>/<service>``. The plant watches those tokens:
before it runs past the time at which frame k's commands apply, it waits until every
live participant has sent a command for frame k, or a wall-clock timeout passes
(counted as a miss, never silent). Several frames may be open at once (the plant
captures ahead of its answers, see :mod:`escher.services.plant.core`). A participant that
dies withdraws its token (at once on SIGKILL, when its link closes), so the plant stops
waiting for it instead of timing out on every frame.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from escher.node import Node

PARTICIPANTS = "lockstep/*/*"


def participant_key(joint: str, service: str) -> str:
    return f"lockstep/{joint}/{service}"


def declare_participant(node: Node, joint: str) -> None:
    """Tell the plant that this node answers every frame with a command for ``joint``."""
    node.declare_token(participant_key(joint, node.service))


@dataclass
class Barrier:
    """Tracks live participants (per joint) and the answers for the current frame."""

    node: Node
    participants: dict[str, set[str]] = field(default_factory=dict)  # joint -> services
    answered: dict[int, set[str]] = field(default_factory=dict)  # open frame -> joints answered
    misses: int = 0

    def __post_init__(self) -> None:
        self.node.watch(PARTICIPANTS, self._on_token)

    def _on_token(self, key: str, alive: bool) -> None:
        joint, service = key.split("/")[-2:]
        services = self.participants.setdefault(joint, set())
        (services.add if alive else services.discard)(service)
        if not services:
            del self.participants[joint]

    @property
    def joints(self) -> set[str]:
        """Joints with at least one live participant."""
        return set(self.participants)

    def open(self, frame: int) -> None:
        """A frame was published: its answers are now expected."""
        self.answered.setdefault(frame, set())

    def answer(self, joint: str, frame: int) -> bool:
        """Record a command; True if it answers an open frame."""
        if frame not in self.answered:
            return False
        self.answered[frame].add(joint)
        return True

    def complete(self, through: int) -> bool:
        """Every open frame up to ``through`` is answered by every live participant."""
        joints = self.joints
        return all(joints <= got for f, got in self.answered.items() if f <= through)

    def wait(self, through: int, timeout: float) -> bool:
        """Spin until frames up to ``through`` are answered, or ``timeout`` (a miss per
        unanswered frame); then close those frames (a later answer to them is stale)."""
        done = self.node.spin(lambda: self.complete(through), timeout=timeout)
        for f in sorted(f for f in self.answered if f <= through):
            missing = sorted(self.joints - self.answered.pop(f))
            if missing and not self.node.stopping:
                self.misses += 1
                self.node.log.warning("frame %d: no command from %s within %.2f s", f, missing, timeout)
        return done


class FrameAssembler:
    """Gathers the parts of each frame (joint state, each eye's observation…) that
    arrive separately and out of step: the plant captures ahead of its answers, so the
    next frame's parts may come before this frame's last one. :meth:`add` returns a
    frame's parts once all ``required`` ones are in, once per frame; parts of frames
    already handed over are ignored, and at most ``keep`` frames wait at a time."""

    def __init__(self, required: tuple[str, ...], keep: int = 8) -> None:
        self.required = required
        self.keep = keep
        self.done = -1
        self._parts: dict[int, dict[str, object]] = {}

    def add(self, frame: int, name: str, part: object) -> dict[str, object] | None:
        if frame <= self.done or name not in self.required:
            return None
        parts = self._parts.setdefault(frame, {})
        parts[name] = part
        if len(parts) < len(self.required):
            while len(self._parts) > self.keep:
                del self._parts[min(self._parts)]
            return None
        self.done = frame
        for f in [f for f in self._parts if f <= frame]:
            del self._parts[f]
        return parts
