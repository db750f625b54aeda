"""The crossing-hosts benchmark runs end to end (not in --quick, so here, briefly).
No timing is asserted: only that both placements ran every frame and were measured."""

from __future__ import annotations

import pytest

from escher.benchmarks import hosts

pytestmark = pytest.mark.system


@pytest.mark.timeout(300)
def test_crossing_hosts_measures_one_host_and_two():
    reason = hosts.unavailable()
    if reason is not None:
        pytest.skip(f"cannot make two hosts here: {reason}")
    out = hosts.crossing_hosts(frames=90, repeats=1)
    (run,) = out["runs"]
    assert run["frames"] == [90, 90], "each placement recorded every frame"
    assert run["one_host_ms"] > 0 and run["two_hosts_ms"] > 0
    assert out["added_ms_per_frame"] == pytest.approx(run["two_hosts_ms"] - run["one_host_ms"])
