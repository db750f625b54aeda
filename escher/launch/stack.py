"""A stack file in the Compose format, parsed into typed, validated models.

Only what a process launcher can honour is modelled; the container-only keys of the
Compose Specification (``image``, ``build``, ``ports``, ...) are accepted and ignored so
that one file serves ``escher up`` and ``docker compose up``. Settings only escher needs
live under ``x-escher`` at the top level and per service, where Compose ignores them.
"""

from __future__ import annotations

import os
import re
import shlex
import warnings
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from escher.errors import StackError
from escher.launch.graph import start_order
from escher.launch.interpolate import UnsetVariableWarning, interpolate_tree, read_env_file
from escher.schemas import keys
from escher.spec import flag_value, process_identity

Condition = Literal["service_started", "service_healthy", "service_completed_successfully"]
RestartPolicy = Literal["no", "on-failure", "always", "unless-stopped"]

TOP_LEVEL_USED = ("name", "services")
TOP_LEVEL_IGNORED = ("version", "networks", "volumes", "secrets", "configs", "include", "models")
SERVICE_USED = ("command", "entrypoint", "environment", "env_file", "depends_on", "restart",
                "healthcheck", "stop_grace_period", "stop_signal", "working_dir", "profiles")
# Container-only keys of the Compose Specification: valid in the file, meaningless here.
SERVICE_IGNORED = (
    "annotations", "attach", "blkio_config", "build", "cap_add", "cap_drop", "cgroup",
    "cgroup_parent", "configs", "container_name", "cpu_count", "cpu_percent", "cpu_period",
    "cpu_quota", "cpu_rt_period", "cpu_rt_runtime", "cpu_shares", "cpus", "cpuset",
    "credential_spec", "deploy", "develop", "device_cgroup_rules", "devices", "dns", "dns_opt",
    "dns_search", "domainname", "expose", "extends", "external_links", "extra_hosts", "gpus",
    "group_add", "hostname", "image", "init", "ipc", "isolation", "label_file", "labels",
    "links", "logging", "mac_address", "mem_limit", "mem_reservation", "mem_swappiness",
    "memswap_limit", "models", "network_mode", "networks", "oom_kill_disable",
    "oom_score_adj", "pid", "pids_limit", "platform", "ports", "post_start", "pre_stop",
    "privileged", "provider", "pull_policy", "read_only", "runtime", "scale", "secrets",
    "security_opt", "shm_size", "stdin_open", "storage_opt", "sysctls", "tmpfs", "tty",
    "ulimits", "use_api_socket", "user", "userns_mode", "uts", "volumes", "volumes_from",
)

_DURATION_PART = re.compile(r"(\d+(?:\.\d+)?)(h|ms|us|m|s)")
_UNIT_SECONDS = {"h": 3600.0, "m": 60.0, "s": 1.0, "ms": 1e-3, "us": 1e-6}


def parse_duration(value: object) -> float:
    """Seconds from a Compose duration (``"1m30s"``, ``"500ms"``, ``"2s"``) or a number."""
    if isinstance(value, bool):
        raise ValueError(f"expected a duration such as '2s' or '500ms', got {value!r}")
    if isinstance(value, int | float):
        return float(value)
    text = str(value).strip()
    parts = list(_DURATION_PART.finditer(text))
    if not text or "".join(p.group(0) for p in parts) != text:
        raise ValueError(f"expected a duration such as '2s', '1m30s' or '500ms', got {value!r}")
    return sum(float(p.group(1)) * _UNIT_SECONDS[p.group(2)] for p in parts)


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, populate_by_name=True)


class Dependency(_Strict):
    """One ``depends_on`` entry: start this service when ``condition`` holds for the other."""

    condition: Condition = "service_started"
    restart: bool = False  # Compose: restart the dependent when this one is restarted (ignored)
    required: bool = True


class Healthcheck(_Strict):
    """A standard Compose healthcheck; escher runs ``test`` on the host."""

    test: list[str] | str | None = None
    interval: float = 1.0  # escher default; Compose's 30 s is too slow for a process stack
    timeout: float = 5.0
    retries: int = Field(default=3, ge=1)
    start_period: float = 0.0
    start_interval: float | None = None
    disable: bool = False

    @field_validator("interval", "timeout", "start_period", "start_interval", mode="before")
    @classmethod
    def _duration(cls, value: object) -> float | None:
        return None if value is None else parse_duration(value)

    @model_validator(mode="after")
    def _test_form(self) -> Healthcheck:
        _ = self.argv  # refuse a malformed test when the file is read, not when it runs
        return self

    @property
    def argv(self) -> list[str] | None:
        """The probe as an argv, or None when disabled (``NONE``, ``disable: true``)."""
        test = self.test
        if self.disable or test is None or test == ["NONE"]:
            return None
        if isinstance(test, str):
            return ["/bin/sh", "-c", test]
        kind, *rest = test
        if kind == "CMD" and rest:
            return rest
        if kind == "CMD-SHELL" and len(rest) == 1:
            return ["/bin/sh", "-c", rest[0]]
        raise ValueError(f"healthcheck.test must be ['CMD', prog, args...], ['CMD-SHELL', "
                         f"'command'], ['NONE'] or a string, got {test!r}")


class ServiceExtension(_Strict):
    """A service's ``x-escher`` block."""

    liveliness: str | None = None
    # The machine this service runs on, for a stack spread over several hosts: `escher up
    # FILE --host NAME` starts only the services placed on NAME. None: any single host.
    host: str | None = Field(default=None, pattern=r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")
    backoff_seconds: float = Field(default=1.0, gt=0)
    backoff_max_seconds: float = Field(default=10.0, gt=0)
    max_restarts: int | None = Field(default=5, ge=0)  # None: no limit
    health_timeout: float | None = None

    @field_validator("backoff_seconds", "backoff_max_seconds", "health_timeout", mode="before")
    @classmethod
    def _duration(cls, value: object) -> float | None:
        return None if value is None else parse_duration(value)


class StackExtension(_Strict):
    """The top-level ``x-escher`` block."""

    connect: list[str] | None = None
    # The launcher's own Zenoh config (relative to the file), for a router that wants
    # credentials: the launcher watches liveliness tokens through it.
    zenoh_config: str | None = None
    state_dir: str | None = None
    health_timeout: float = 30.0
    name: str | None = None

    @field_validator("health_timeout", mode="before")
    @classmethod
    def _duration(cls, value: object) -> float:
        return parse_duration(value)

    @field_validator("connect", mode="before")
    @classmethod
    def _one_or_many(cls, value: object) -> object:
        return [value] if isinstance(value, str) else value


class Service(_Strict):
    """One service: a command run as a child process in its own process group."""

    name: str
    command: list[str]
    environment: dict[str, str | None] = Field(default_factory=dict)
    env_file: list[str] = Field(default_factory=list)
    depends_on: dict[str, Dependency] = Field(default_factory=dict)
    restart: RestartPolicy = "no"
    healthcheck: Healthcheck | None = None
    stop_grace_period: float = 2.0
    stop_signal: str = "SIGTERM"
    working_dir: str | None = None
    profiles: list[str] = Field(default_factory=list)
    x: ServiceExtension = Field(default_factory=ServiceExtension, alias="x-escher")

    @field_validator("stop_grace_period", mode="before")
    @classmethod
    def _duration(cls, value: object) -> float:
        return parse_duration(value)

    @field_validator("restart", mode="before")
    @classmethod
    def _restart(cls, value: object) -> object:
        # YAML 1.1 reads a bare `no` as False; Compose means the policy "no".
        return "no" if value is False else value

    @field_validator("env_file", mode="before")
    @classmethod
    def _env_files(cls, value: object) -> object:
        if isinstance(value, str):
            return [value]
        if isinstance(value, list):
            return [v["path"] if isinstance(v, dict) else v for v in value]
        return value

    @property
    def uses_liveliness(self) -> bool:
        return self.x.liveliness is not None

    @property
    def probe(self) -> list[str] | None:
        """The command healthcheck, unless liveliness (which takes precedence) is set."""
        if self.uses_liveliness or self.healthcheck is None:
            return None
        return self.healthcheck.argv

    @property
    def has_health(self) -> bool:
        return self.uses_liveliness or self.probe is not None


class Stack(_Strict):
    """A parsed stack file: the project, its services in file order, escher settings."""

    name: str
    path: Path
    project_dir: Path
    services: dict[str, Service]
    x: StackExtension = Field(default_factory=StackExtension)
    env: dict[str, str] = Field(default_factory=dict, repr=False)  # interpolation values
    warnings: list[str] = Field(default_factory=list)  # e.g. unset variables, for the CLI
    host: str | None = None  # `up --host NAME`: this launcher runs NAME's services only

    @property
    def hosts(self) -> list[str]:
        """The host names services are placed on, sorted."""
        return sorted({s.x.host for s in self.services.values() if s.x.host is not None})

    def runs_here(self, name: str) -> bool:
        """Does this launcher start ``name``? All services without ``--host``; with it, the
        services placed on that host (an unplaced service then runs on no host)."""
        return self.host is None or self.services[name].x.host == self.host

    def state_dir(self, environ: Mapping[str, str] | None = None) -> Path:
        """``$ESCHER_STATE_DIR`` or ``x-escher.state_dir`` (relative to the file) or the
        user's state folder (:func:`user_state_root`), then the project."""
        return state_dir_for(self.name, environ, self.x.state_dir, self.project_dir)

    def service_env(self, service: Service, base: Mapping[str, str]) -> dict[str, str]:
        """The child's environment: ``base``, then env_file entries, then ``environment``."""
        env = dict(base)
        for entry in service.env_file:
            env.update(read_env_file(self.project_dir / entry))
        for key, value in service.environment.items():
            if value is None:  # Compose: a bare name takes the launcher's value, if any
                if key in base:
                    env[key] = base[key]
            else:
                env[key] = value
        env.setdefault("PYTHONUNBUFFERED", "1")  # Python children print line by line
        env["ESCHER_PROJECT"] = self.name
        env["ESCHER_SERVICE"] = service.name
        return env

    def cwd(self, service: Service) -> Path:
        """Children run in the stack file's folder, or their ``working_dir`` relative to it."""
        return self.project_dir / (service.working_dir or ".")


def state_dir_for(project: str, environ: Mapping[str, str] | None = None,
                  configured: str | None = None, base: Path | None = None) -> Path:
    """Where a project's state file and logs live (see :meth:`Stack.state_dir`): never
    the working directory, so that a stack is the same project wherever it is started
    from, as compose finds its project by name."""
    environ = os.environ if environ is None else environ
    root = environ.get("ESCHER_STATE_DIR") or configured
    if root:
        path = Path(root).expanduser()
        root_path = path if path.is_absolute() else (base or Path.cwd()) / path
    else:
        root_path = user_state_root(environ)
    return (root_path / project).resolve()


def user_state_root(environ: Mapping[str, str] | None = None) -> Path:
    """The launcher's default state folder: ``$XDG_STATE_HOME/escher``, else
    ``~/.local/state/escher`` (one per user, like compose's one daemon)."""
    environ = os.environ if environ is None else environ
    base = environ.get("XDG_STATE_HOME") or str(Path(environ.get("HOME") or Path.home()) / ".local" / "state")
    return Path(base).expanduser() / "escher"


def normalize_project_name(name: str) -> str:
    """Compose's rule: lower case letters, digits, ``-`` and ``_``; first a letter or digit."""
    clean = re.sub(r"[^a-z0-9_-]", "", name.lower()).lstrip("-_")
    if not clean:
        raise StackError(f"project name {name!r} has no letters or digits; set a top-level "
                         "'name:' or pass -p NAME")
    return clean


def _normalise_service(name: str, raw: object) -> dict[str, Any]:
    if not isinstance(raw, dict):
        raise StackError(f"service {name!r} must be a mapping, got {type(raw).__name__}")
    for key in raw:
        if key not in SERVICE_USED and key not in SERVICE_IGNORED and not str(key).startswith("x-"):
            raise StackError(f"service {name!r}: unknown key {key!r}; escher uses "
                             f"{', '.join(SERVICE_USED)} and x-escher (plus Compose's "
                             "container-only keys, which it ignores)")
    data: dict[str, Any] = {k: v for k, v in raw.items() if k in SERVICE_USED or k == "x-escher"}
    entry, command = data.pop("entrypoint", None), data.get("command")
    argv = [*_argv(entry, name, "entrypoint"), *_argv(command, name, "command")]
    if not argv:
        raise StackError(f"service {name!r} has no command: escher runs each service's "
                         "'command' (a string or a list) as a child process")
    data["command"] = argv
    env = data.get("environment")
    if isinstance(env, list):
        pairs = [str(item).partition("=") for item in env]
        data["environment"] = {k: (v if sep else None) for k, sep, v in pairs}
    elif isinstance(env, dict):
        data["environment"] = {str(k): (None if v is None else str(v)) for k, v in env.items()}
    deps = data.get("depends_on")
    if isinstance(deps, list):
        data["depends_on"] = {str(d): {} for d in deps}
    return {"name": name, **data}


def _with_default_health(service: Service, env: Mapping[str, str]) -> Service:
    """A service that runs an escher node is healthy when its liveliness token
    ``escher/<head>/alive/<identity>`` is present, unless its ``x-escher.liveliness`` says
    otherwise: the identity is the one its registered spec gives the command
    (:func:`escher.spec.process_identity`), the head its ``--head`` flag's, else its
    environment's ``ESCHER_HEAD``, else ``head``. As a declared one, this token takes
    precedence over a ``healthcheck`` (which a stack file keeps for Compose)."""
    if service.x.liveliness is not None:
        return service
    identity = process_identity(service.command)
    if identity is None:
        return service
    head = (flag_value(service.command, "--head") or service.environment.get("ESCHER_HEAD")
            or env.get("ESCHER_HEAD") or keys.DEFAULT_HEAD)
    x = service.x.model_copy(update={"liveliness": f"{keys.ROOT}/{head}/{keys.alive(identity)}"})
    return service.model_copy(update={"x": x})


def _argv(value: object, service: str, key: str) -> list[str]:
    if value is None:
        return []
    if isinstance(value, str):
        try:
            return shlex.split(value)
        except ValueError as exc:
            raise StackError(f"service {service!r}: cannot split {key} {value!r}: {exc}") from exc
    if isinstance(value, list):
        return [str(v) for v in value]
    raise StackError(f"service {service!r}: {key} must be a string or a list, got {value!r}")


def _describe(exc: ValidationError, service: str | None) -> str:
    first = exc.errors()[0]
    loc = ".".join(str(p) for p in first["loc"])
    where = f"service {service!r}: " if service else ""
    return f"{where}{loc}: {first['msg']} (got {first.get('input')!r})"


# Compose's service-name characters, starting with a letter or digit: a name is also a log
# file's name in the state folder, so it must not be able to climb out of it.
SERVICE_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,127}")


def _refuse_retired_mode(path: Path, text: str, env: Mapping[str, str]) -> None:
    """ESCHER_MODE meant both the controllers' mode here and the Zenoh session mode."""
    from escher.zconf import RETIRED_MODE

    if "ESCHER_MODE" in env:
        raise StackError(RETIRED_MODE)
    if re.search(r"\$\{?ESCHER_MODE\b", text):
        raise StackError(f"{path} uses ESCHER_MODE, which also set the Zenoh session mode: "
                         "name the controllers' mode ESCHER_FEL_MODE, as deploy/head.yaml does")


def load_stack(path: str | Path, environ: Mapping[str, str] | None = None,
               project: str | None = None, host: str | None = None) -> Stack:
    """Read, interpolate and validate a stack file; every problem is a :class:`StackError`.

    With ``host``, the stack is that host's share of a multi-host file: its project (and so
    its state dir) is ``<name>-<host>``, so two hosts' launchers never share state, even
    on one machine.
    """
    path = Path(path).resolve()
    environ = dict(os.environ if environ is None else environ)
    try:
        text = path.read_text(encoding="utf-8")
        raw = yaml.safe_load(text)
    except OSError as exc:
        raise StackError(f"cannot read stack file {path}: {exc.strerror}") from exc
    except yaml.YAMLError as exc:
        raise StackError(f"{path} is not valid YAML: {exc}") from exc
    if not isinstance(raw, dict):
        raise StackError(f"{path}: a stack file is a mapping with a 'services' key")
    for key in raw:
        if key not in TOP_LEVEL_USED + TOP_LEVEL_IGNORED and not str(key).startswith("x-"):
            raise StackError(f"{path}: unknown top-level key {key!r}; valid keys are "
                             f"{', '.join(TOP_LEVEL_USED + TOP_LEVEL_IGNORED)} and x-*")
    dotenv = path.parent / ".env"
    env = {**(read_env_file(dotenv) if dotenv.is_file() else {}), **environ}
    _refuse_retired_mode(path, text, env)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", UnsetVariableWarning)
        data = interpolate_tree(raw, env)
    notes = [str(w.message) for w in caught if issubclass(w.category, UnsetVariableWarning)]
    services_raw = data.get("services")
    if not isinstance(services_raw, dict) or not services_raw:
        raise StackError(f"{path}: 'services' must be a non-empty mapping of name -> service")
    services: dict[str, Service] = {}
    for name, body in services_raw.items():
        if not SERVICE_NAME.fullmatch(str(name)):
            raise StackError(f"{path}: service name {str(name)[:60]!r} is not valid: letters, digits, "
                             "'.', '_' and '-', starting with a letter or digit (it names a log file)")
        try:
            services[str(name)] = _with_default_health(
                Service.model_validate(_normalise_service(str(name), body)), env)
        except ValidationError as exc:
            raise StackError(f"{path}: {_describe(exc, str(name))}") from exc
    try:
        ext = StackExtension.model_validate(data.get("x-escher") or {})
    except ValidationError as exc:
        raise StackError(f"{path}: x-escher.{_describe(exc, None)}") from exc
    name = project or data.get("name") or ext.name or path.parent.name
    if host is not None:
        placed = sorted({s.x.host for s in services.values() if s.x.host is not None})
        if host not in placed:
            where = (f"hosts in this file: {', '.join(placed)}" if placed else
                     "no service has an x-escher.host")
            raise StackError(f"{path}: no service is placed on host {host!r} ({where})")
        if project is None:
            name = f"{name}-{host}"
    stack = Stack(name=normalize_project_name(str(name)), path=path, project_dir=path.parent,
                  services=services, x=ext, env=env, warnings=notes, host=host)
    start_order(stack.services)  # validates references and refuses cycles
    return stack
