"""A service's contract, declared once: what it is called, what it reads and writes.

Every service declares a :class:`ServiceSpec` in a light module beside its core
(``services/<name>/spec.py``, importing only the schemas), and registers it under the
entry-point group ``escher.services`` (``pyproject.toml``). From the specs, and from
nothing else, escher derives:

- the process names: one per instance (``fel-vergence_left``), used as the Zenoh
  identity in a secure deployment, the liveliness token ``alive/<identity>``, the
  config and progress queryables, the state file and the stack files' service name;
- the access rules of a secure router (:mod:`escher.security`): an identity may put only
  on its declared outputs, declare only its own tokens, serve only its own queryables;
- the launcher's default health check (``alive/<identity>`` for an ``escher run`` command);
- the key table of docs/ARCHITECTURE.md (:func:`key_table`, checked by a test);
- the conformance checks (:mod:`escher.check`), which start the service on an in-memory
  bus, fuzz its inputs and hold what it publishes to its declared outputs.

A service outside this repository registers the same way, from its own package's
entry points, or (no packaging) by naming ``module:ATTRIBUTE`` in ``ESCHER_SERVICES``
(comma-separated), which every escher process reads when it first needs the registry.
The framework never imports a service module by name: it only loads what is registered.
"""

from __future__ import annotations

import importlib
import os
import re
import threading
from collections.abc import Iterator
from dataclasses import dataclass
from importlib.metadata import entry_points
from pathlib import Path
from typing import Literal

from escher.errors import ConfigError
from escher.schemas.base import Message
from escher.schemas.messages import EYES, JOINTS, JointCommand

GROUP = "escher.services"
ENV = "ESCHER_SERVICES"

Per = Literal["joint", "eye"]
INSTANCES: dict[str, tuple[str, ...]] = {"joint": JOINTS, "eye": EYES}
Lockstep = Literal["joint", "memory"]
_PLACEHOLDER = re.compile(r"\{(joint|eye)\}")


@dataclass(frozen=True)
class Port:
    """One input or output: a head-relative key pattern and the schema on it.

    ``key`` may hold ``{joint}`` or ``{eye}`` (the service instance's own), or ``*`` (one
    chunk: any joint, any eye). ``every`` says whether the service needs every sample (a
    lockstep input, a recording) or only the newest (a display's frames)."""

    key: str
    schema: type[Message]
    every: bool = True

    def resolve(self, instance: str | None) -> str:
        """The key for one instance (``None``: a process for every instance, ``*``)."""
        return _PLACEHOLDER.sub(instance or "*", self.key)

    @property
    def pattern(self) -> str:
        """The key with the instance placeholder as ``*``: what any instance may use."""
        return _PLACEHOLDER.sub("*", self.key)


@dataclass(frozen=True)
class ServiceSpec:
    """The declared contract of one service (see the module's doc).

    ``name`` is what ``escher run NAME`` takes; ``module`` implements it (``add_arguments``,
    ``run``, optionally ``check_arguments``, see :mod:`escher.service`). ``per`` says whether
    it runs one instance per joint (``--joint J``) or per eye; each instance is the process
    ``<name>-<instance>``. ``lockstep`` says whether the plant waits for it every frame
    (as its joint's controller, or as the memory). ``state`` is its state file, relative to
    the state folder (``$ESCHER_STATE_DIR`` or ``.escher``), with ``{head}`` and
    ``{identity}`` filled in. ``secure`` says whether a secure deployment makes it an
    identity (credentials and access rules); a demo may not need one. Every service
    answers ``<identity>/progress`` and may answer ``<identity>/config``."""

    name: str
    module: str | None  # None: not started by ``escher run`` (a tool with its own command)
    summary: str
    per: Per | None = None
    whole: bool = False  # also runs as one process for every instance, named ``<name>``
    inputs: tuple[Port, ...] = ()
    outputs: tuple[Port, ...] = ()
    lockstep: Lockstep | None = None
    state: str | None = None
    secure: bool = True
    name_flag: str | None = None  # a flag whose value renames the process (a second recorder)
    # The flags a conformance check (escher.check) runs it with, beside its instance's: no
    # state file, a bounded run; ``{tmp}`` is a fresh folder.
    check_args: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if not re.fullmatch(r"[a-z][a-z0-9-]*", self.name):
            raise ValueError(f"service name {self.name!r}: lower-case letters, digits and '-'")
        for port in (*self.inputs, *self.outputs):
            if _PLACEHOLDER.search(port.key) and self.per is None:
                raise ValueError(f"{self.name}: {port.key!r} names an instance, but the service has none")
        if self.lockstep == "joint" and self.per != "joint":
            raise ValueError(f"{self.name}: a joint's lockstep participant runs per joint")

    def instances(self) -> tuple[str | None, ...]:
        if self.per is None:
            return (None,)
        return ((None,) if self.whole else ()) + INSTANCES[self.per]

    def identity(self, instance: str | None = None) -> str:
        """The process's one name: ``<name>`` or ``<name>-<instance>``."""
        if self.per is None or (instance is None and self.whole):
            if instance is not None:
                raise ValueError(f"{self.name} has no instances, got {instance!r}")
            return self.name
        if instance not in INSTANCES[self.per]:
            raise ValueError(f"{self.name} runs per {self.per}: expected one of "
                             f"{list(INSTANCES[self.per])}, got {instance!r}")
        return f"{self.name}-{instance}"

    def identities(self) -> list[str]:
        return [self.identity(i) for i in self.instances()]

    def writes(self, instance: str | None = None) -> list[str]:
        """The head-relative keys this instance publishes on."""
        return [port.resolve(instance) for port in self.outputs]

    def lockstep_joint(self, instance: str | None = None) -> str | None:
        """The joint this instance answers in lockstep (``memory`` for the memory), if any."""
        if self.lockstep == "joint":
            return instance
        return self.lockstep

    def state_file(self, head: str, instance: str | None = None) -> str | None:
        if self.state is None:
            return None
        return self.state.format(head=head, identity=self.identity(instance))


def joint_controller(name: str, module: str | None, summary: str, inputs: tuple[Port, ...],
                     outputs: tuple[Port, ...] = (), *, state: str | None = None, secure: bool = True,
                     check_args: tuple[str, ...] = ()) -> ServiceSpec:
    """The spec of a joint's controller: one process per joint that answers its joint's
    every frame in lockstep with a command on ``joint/{joint}/command`` (then ``outputs``);
    the rest as :class:`ServiceSpec` has it."""
    return ServiceSpec(name=name, module=module, summary=summary, per="joint", inputs=inputs,
                       outputs=(Port("joint/{joint}/command", JointCommand), *outputs),
                       lockstep="joint", state=state, secure=secure, check_args=check_args)


def process_identity(argv: list[str]) -> str | None:
    """The process name an ``escher run NAME ...`` (or ``escher router``) command line runs
    as, from the registered spec and the instance its flags choose; None for any other
    command, or an unknown service."""
    if argv[:1] and Path(argv[0]).name.startswith("python") and argv[1:3] == ["-m", "escher.cli"]:
        argv = ["escher", *argv[3:]]
    if not argv or Path(argv[0]).name != "escher" or len(argv) < 2:
        return None
    if argv[1] == "router":
        return "router"
    if argv[1] != "run" or len(argv) < 3:
        return None
    try:
        spec = REGISTRY.get(argv[2])
    except ConfigError:
        return None
    flags = argv[3:]
    if spec.name_flag and flag_value(flags, spec.name_flag):
        return flag_value(flags, spec.name_flag)
    value = flag_value(flags, f"--{spec.per}") if spec.per else None
    try:
        return spec.identity(value if spec.per and value in INSTANCES[spec.per] else None)
    except ValueError:
        return None


def flag_value(argv: list[str], flag: str) -> str | None:
    """The value of ``flag`` (``--flag V`` or ``--flag=V``) in an argument list, if given."""
    for i, word in enumerate(argv):
        if word == flag and i + 1 < len(argv):
            return argv[i + 1]
        if word.startswith(flag + "="):
            return word[len(flag) + 1:]
    return None


def state_dir() -> Path:
    """The state folder: ``$ESCHER_STATE_DIR``, else ``.escher`` in the working directory."""
    return Path(os.environ.get("ESCHER_STATE_DIR", ".escher"))


class Registry:
    """The registered services, loaded lazily from entry points and ``$ESCHER_SERVICES``."""

    def __init__(self) -> None:
        self._specs: dict[str, ServiceSpec] = {}
        self._loaded = False
        # Threads may ask at once (`escher reproduce --jobs`): one loads, the others wait for
        # it; the loading thread asking again while it loads (a service module that looks
        # at the registry) sees what is loaded so far.
        self._lock = threading.RLock()
        self._loading = False

    def register(self, spec: ServiceSpec) -> ServiceSpec:
        known = self._specs.get(spec.name)
        if known is not None and known != spec:
            raise ConfigError(f"service {spec.name!r} is registered twice ({known.module}, {spec.module})")
        self._specs[spec.name] = spec
        return spec

    def _load(self) -> None:
        if self._loaded:
            return
        with self._lock:
            if self._loaded or self._loading:
                return
            self._loading = True
            try:
                for point in entry_points(group=GROUP):
                    self.register(_checked(point.load(), point.value))
                for item in filter(None, (part.strip() for part in os.environ.get(ENV, "").split(","))):
                    self.register(_checked(load_object(item), item))
            finally:
                self._loading = False
                self._loaded = True

    def __iter__(self) -> Iterator[ServiceSpec]:
        self._load()
        return iter(sorted(self._specs.values(), key=lambda s: s.name))

    def names(self) -> list[str]:
        return [spec.name for spec in self]

    def get(self, name: str) -> ServiceSpec:
        self._load()
        if name not in self._specs:
            raise ConfigError(f"unknown service {name!r}; expected one of {self.names()}")
        return self._specs[name]

    def owner(self, identity: str) -> tuple[ServiceSpec, str | None]:
        """The spec and instance a process name belongs to."""
        for spec in self:
            for instance in spec.instances():
                if spec.identity(instance) == identity:
                    return spec, instance
        raise ConfigError(f"no registered service runs as {identity!r}")

    def identities(self, secure_only: bool = True) -> list[str]:
        return [i for spec in self if spec.secure or not secure_only for i in spec.identities()]

    def unregister(self, name: str) -> None:
        """Forget a service (tests registering throwaway services clean up with it)."""
        self._specs.pop(name, None)


def load_object(reference: str, what: str = ENV) -> object:
    """``package.module:ATTRIBUTE`` → the attribute (a bad reference is a ConfigError naming
    ``what`` asked for it)."""
    module, sep, attribute = reference.partition(":")
    if not sep or not module or not attribute:
        raise ConfigError(f"{what}: expected module:ATTRIBUTE, got {reference!r}")
    try:
        return getattr(importlib.import_module(module), attribute)
    except (ImportError, AttributeError) as exc:
        raise ConfigError(f"{what}: cannot load {reference!r}: {exc}") from exc


def _checked(obj: object, where: str) -> ServiceSpec:
    if not isinstance(obj, ServiceSpec):
        raise ConfigError(f"{where} is not a ServiceSpec (got {type(obj).__name__})")
    return obj


REGISTRY = Registry()


def _keys_of(ports: tuple[Port, ...]) -> str:
    return ", ".join(f"`{p.key}`" + ("" if p.every else " (newest)") for p in ports) or "—"


def service_table(registry: Registry = REGISTRY) -> str:
    """The Markdown table of the registered services (docs/ARCHITECTURE.md holds it)."""
    lines = ["| service | process | reads | publishes | lockstep | state |", "|---|---|---|---|---|---|"]
    for spec in registry:
        process = spec.name if spec.per is None else (
            f"{spec.name}-<{spec.per}>" + (f" or {spec.name}" if spec.whole else ""))
        lock = {None: "—", "joint": "its joint", "memory": "as the memory"}[spec.lockstep]
        state = f"`{spec.state}`" if spec.state else "—"
        lines.append(f"| {spec.name} | `{process}` | {_keys_of(spec.inputs)} | {_keys_of(spec.outputs)} "
                     f"| {lock} | {state} |")
    return "\n".join(lines)


def key_table(registry: Registry = REGISTRY) -> str:
    """The Markdown table of every declared output key: who publishes it, its schema, and
    who reads it (docs/ARCHITECTURE.md holds this table; a test keeps it current)."""
    rows: dict[tuple[str, str], tuple[set[str], set[str]]] = {}
    specs = list(registry)
    for spec in specs:
        for port in spec.outputs:
            writers, readers = rows.setdefault((port.pattern, port.schema.__name__), (set(), set()))
            writers.add(spec.name)
    for spec in specs:
        for port in spec.inputs:
            for (key, _schema), (_, readers) in rows.items():
                if _overlaps(port.pattern, key):
                    readers.add(spec.name)
    lines = ["| key (under `escher/<head>/`) | schema | published by | read by |", "|---|---|---|---|"]
    for (key, schema), (writers, readers) in sorted(rows.items()):
        lines.append(f"| `{key}` | `{schema}` | {', '.join(sorted(writers))} | "
                     f"{', '.join(sorted(readers)) or '(recorder, tools)'} |")
    return "\n".join(lines)


def _overlaps(a: str, b: str) -> bool:
    """Whether two key patterns of ``*`` and ``**`` chunks can match a common key."""
    pa, pb = a.split("/"), b.split("/")
    if "**" in pa or "**" in pb:
        head_a, head_b = pa[:pa.index("**")] if "**" in pa else pa, pb[:pb.index("**")] if "**" in pb else pb
        n = min(len(head_a), len(head_b))
        return all(x == y or "*" in (x, y) for x, y in zip(head_a[:n], head_b[:n], strict=True))
    return len(pa) == len(pb) and all(x == y or "*" in (x, y) for x, y in zip(pa, pb, strict=True))


def generated_docs(registry: Registry = REGISTRY) -> dict[str, str]:
    """The generated blocks of docs/ARCHITECTURE.md, by marker name."""
    return {"services": service_table(registry), "keys": key_table(registry)}


if __name__ == "__main__":  # python -m escher.spec: the tables, to paste into the docs
    from escher.spec import generated_docs as _generated  # (the registry's own classes, not __main__'s)

    for marker, table in _generated().items():
        print(f"<!-- generated: {marker} (python -m escher.spec) -->\n{table}\n<!-- end: {marker} -->\n")
