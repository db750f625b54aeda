"""The ``depends_on`` graph: start order, the services a selection pulls in, stop waves."""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import TYPE_CHECKING

from escher.errors import StackError

if TYPE_CHECKING:
    from escher.launch.stack import Service


def start_order(services: Mapping[str, Service]) -> list[str]:
    """Every service after all it depends on; ties keep file order (so output is stable).

    Raises :class:`StackError` on a dependency that does not exist or on a cycle, naming it.
    """
    for name, service in services.items():
        for dep in service.depends_on:
            if dep not in services:
                raise StackError(f"service {name!r} depends on {dep!r}, which is not a service "
                                 f"of this stack (services: {', '.join(services)})")
    order: list[str] = []
    done: set[str] = set()
    pending = list(services)
    while pending:
        ready = [n for n in pending if all(d in done for d in services[n].depends_on)]
        if not ready:
            raise StackError(f"depends_on has a cycle: {' -> '.join(_cycle(services, pending))}")
        for name in ready:
            order.append(name)
            done.add(name)
        pending = [n for n in pending if n not in done]
    return order


def _cycle(services: Mapping[str, Service], pending: list[str]) -> list[str]:
    """One cycle among ``pending`` (every pending service has an unfinished dependency)."""
    path = [pending[0]]
    while True:
        nxt = next(d for d in services[path[-1]].depends_on if d in pending)
        if nxt in path:
            return path[path.index(nxt):] + [nxt]
        path.append(nxt)


def closure(services: Mapping[str, Service], selected: Iterable[str]) -> list[str]:
    """``selected`` plus everything they depend on, transitively, in start order."""
    wanted: set[str] = set()
    stack = list(selected)
    while stack:
        name = stack.pop()
        if name not in services:
            raise StackError(f"no such service {name!r}; services: {', '.join(services)}")
        if name not in wanted:
            wanted.add(name)
            stack.extend(services[name].depends_on)
    return [n for n in start_order(services) if n in wanted]


def stop_waves(services: Mapping[str, Service], names: Iterable[str]) -> list[list[str]]:
    """Groups to stop one after another: dependents before what they depend on.

    A service's wave is its depth (longest dependency chain below it), deepest first, so
    every service in a wave can be stopped in parallel.
    """
    depth: dict[str, int] = {}
    for name in start_order(services):
        depth[name] = 1 + max((depth[d] for d in services[name].depends_on), default=-1)
    chosen = [n for n in start_order(services) if n in set(names)]
    waves: dict[int, list[str]] = {}
    for name in chosen:
        waves.setdefault(depth[name], []).append(name)
    return [waves[level] for level in sorted(waves, reverse=True)]
