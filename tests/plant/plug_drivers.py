"""Driver factories a stack names with ``--driver MODULE:FACTORY`` (tests only)."""

from __future__ import annotations

from escher.services.optics.description import HeadDescription
from escher.services.plant.driver import SimDriver
from escher.services.plant.stimuli import Scenario

BUILT: list[str] = []


class CountingDriver(SimDriver):
    """The simulated head, standing in for a driver of another package."""


def counting(scenario: Scenario, head: HeadDescription) -> SimDriver:
    BUILT.append(scenario.name)
    return CountingDriver(scenario, head.head, head.lens)


class _Unclipped(SimDriver):
    def command(self, joint: str, kind: str, value: float) -> float:
        super().command(joint, kind, value)
        return value


def unclipped(scenario: Scenario, head: HeadDescription) -> SimDriver:
    return _Unclipped(scenario, head.head, head.lens)


NOT_CALLABLE = 3
