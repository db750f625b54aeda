"""Node.every: timers on the spin thread, replacing hand-rolled loops in the services."""

from __future__ import annotations

import threading

import pytest

from escher.bus import MemoryBus
from escher.node import Node


def test_a_timer_runs_on_the_spin_thread_while_spin_runs():
    node = Node("timed", "t", MemoryBus())
    calls: list[str] = []

    def tick() -> None:
        calls.append(threading.current_thread().name)
        if len(calls) == 3:
            node.request_stop()

    node.every(0.01, tick)
    spinner = threading.Thread(target=node.spin, name="spinner")
    spinner.start()
    spinner.join(30)
    assert not spinner.is_alive()
    assert calls == ["spinner"] * 3
    node.close()


def test_a_timer_waits_a_period_before_its_first_call_and_needs_a_positive_period():
    node = Node("timed", "t", MemoryBus())
    calls: list[int] = []
    node.every(3600.0, lambda: calls.append(1))
    assert node.spin(timeout=0.05) is False  # spun to its timeout, the timer not yet due
    assert calls == []
    with pytest.raises(ValueError, match="positive"):
        node.every(0.0, lambda: None)
    node.close()
