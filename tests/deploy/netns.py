"""Two test hosts on one machine: network namespaces joined by a veth pair
(:mod:`escher.benchmarks.hosts`, which the crossing-hosts benchmark uses too). Where
they cannot be made (no root, no iproute2), the test skips and says why.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

import pytest

from escher.benchmarks import hosts
from escher.benchmarks.hosts import Host, Link

__all__ = ["Host", "Link", "two_hosts"]


@contextmanager
def two_hosts(subnet: int | None = None) -> Iterator[Link]:
    """Two namespaces, ``10.<x>.<y>.1`` and ``.2`` on a veth pair; removed afterwards."""
    reason = hosts.unavailable()
    if reason is not None:
        pytest.skip(f"cannot make test hosts: {reason}")
    with hosts.two_hosts(subnet) as link:
        yield link
