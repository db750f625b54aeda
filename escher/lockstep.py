"""The lockstep barrier: which controllers must answer a frame, and have they?

A service that commands a joint declares, besides its ``alive/<service>`` token, a
*participant* token ``lockstep/<joint>/<service>``. The plant watches those tokens:
for frame k it waits until every live participant has sent a command for frame k,
or a wall-clock timeout passes (counted as a miss, never silent). A participant that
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
    frame: int = -1
    answered: set[str] = field(default_factory=set)  # joints answered for ``frame``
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

    def begin(self, frame: int) -> None:
        self.frame, self.answered = frame, set()

    def answer(self, joint: str, frame: int) -> bool:
        """Record a command; True if it answers the current frame."""
        if frame != self.frame:
            return False
        self.answered.add(joint)
        return True

    def complete(self) -> bool:
        return self.joints <= self.answered

    def wait(self, timeout: float) -> bool:
        """Spin until every live participant answered, or ``timeout`` (a counted miss)."""
        if self.node.spin(self.complete, timeout=timeout):
            return True
        if not self.node.stopping:
            self.misses += 1
            missing = sorted(self.joints - self.answered)
            self.node.log.warning("frame %d: no command from %s within %.2f s", self.frame, missing, timeout)
        return False
