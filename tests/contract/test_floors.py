"""The import floors (issue: the service contract, clean floors), read from the source:

- a service (a process: every registered spec's package) imports no other service; what
  several need, the head model and its image formation, is the ``optics`` library;
- a pure core (``core.py`` of a service) imports neither the node, the bus nor the lockstep
  adapter: it is driven by calls, so it is tested without Zenoh;
- the framework's runtime (``escher/`` but its command line, which gathers the tools'
  subcommands) names no service module.
The experiment package and the Gymnasium environment are tools, not services: they compose
stacks of services (and score their recordings), so they may read their pure modules
(scenarios, the map's maths, the recording reader)."""

from __future__ import annotations

import ast
from pathlib import Path

from escher.spec import REGISTRY

ROOT = Path(__file__).resolve().parents[2]
LIBRARIES = {"optics"}
TOOLS = {"experiment", "gym"}  # (they compose services: stacks, scenarios)
RUNTIME_ONLY = {"node", "bus", "lockstep"}


def _imports(path: Path) -> set[str]:
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            found.add(node.module)
        elif isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
    return found


def _package(module: str) -> str | None:
    parts = module.split(".")
    return parts[2] if parts[:2] == ["escher", "services"] and len(parts) > 2 else None


def test_no_service_imports_another():
    services = {spec.module.split(".")[2] for spec in REGISTRY
                if spec.module and spec.module.startswith("escher.services.")}
    assert {"plant", "vision", "fel", "memory", "oracle", "recorder"} <= services
    crossings = []
    for folder in sorted((ROOT / "services").iterdir()):
        if not folder.is_dir() or folder.name in TOOLS | LIBRARIES or folder.name.startswith("_"):
            continue
        for path in sorted(folder.rglob("*.py")):
            for module in _imports(path):
                other = _package(module)
                if other and other != folder.name and other not in LIBRARIES:
                    crossings.append(f"{path.relative_to(ROOT)} imports {module}")
    assert not crossings, "\n".join(crossings)


def test_the_optics_library_imports_no_service():
    for path in sorted((ROOT / "services" / "optics").rglob("*.py")):
        assert not {m for m in _imports(path) if _package(m) and _package(m) != "optics"}, path


def test_cores_never_import_the_runtime():
    for path in sorted((ROOT / "services").rglob("core.py")):
        runtime = {m for m in _imports(path) if m.startswith("escher.") and m.split(".")[1] in RUNTIME_ONLY}
        assert not runtime, f"{path.relative_to(ROOT)} imports {runtime}"


def test_the_runtime_names_no_service():
    for path in sorted((ROOT / "escher").rglob("*.py")):
        if path.name == "cli.py" and path.parent.name == "escher":
            continue  # the command line gathers the tools' subcommands (router, view, reproduce, ...)
        named = {m for m in _imports(path) if _package(m)}
        assert not named, f"{path.relative_to(ROOT)} imports {named}"


def test_only_the_transport_seam_imports_zenoh():
    """Everything else talks to a :class:`escher.bus.Bus` (and so runs on the in-memory one)."""
    users = sorted(str(path.relative_to(ROOT)) for folder in ("escher", "services", "schemas", "benchmarks")
                   for path in (ROOT / folder).rglob("*.py")
                   if any(m == "zenoh" or m.startswith("zenoh.") for m in _imports(path)))
    assert users == ["escher/bus.py", "escher/zconf.py"]


def test_a_bus_closes_as_a_context_manager():
    from escher.bus import MemoryBus

    with MemoryBus() as bus:
        bus.token("escher/t/alive/x")
        assert bus.alive("escher/t/**")
    assert bus.closed and not MemoryBus(bus).alive("escher/t/**")
