"""Zenoh session settings: one typed object, built from CLI, environment and deploy files.

Every escher process opens its Zenoh session from a :class:`ZenohSettings`. The
defaults are the single-host stack's: a client that connects to the embedded router
on loopback, with multicast scouting off so that concurrent test runs (each on its own
port) never discover one another.

Environment variables (read by :meth:`ZenohSettings.from_env`, overridden by CLI flags):

``ESCHER_CONNECT``   comma-separated endpoints to connect to (``tcp/127.0.0.1:7447``)
``ESCHER_LISTEN``    comma-separated endpoints to listen on
``ESCHER_ZENOH_MODE``  ``client`` (default), ``peer`` or ``router``
``ESCHER_ZENOH_CONFIG``  a Zenoh JSON5 config file, applied first (TLS, auth, ACL live there)

``ESCHER_MODE`` is refused: it once set the session mode, while the stack files used it
for the controllers' mode (now ``ESCHER_FEL_MODE``), so ``ESCHER_MODE=held`` broke every
session and ``peer`` changed both. A peer, like a router, listens on loopback only unless
``--listen``/``ESCHER_LISTEN`` or a config file says otherwise.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import TYPE_CHECKING, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator

from escher.errors import ConfigError

if TYPE_CHECKING:
    import zenoh

DEFAULT_PORT = 7447
DEFAULT_ENDPOINT = f"tcp/127.0.0.1:{DEFAULT_PORT}"
PEER_LISTEN = "tcp/127.0.0.1:0"  # a peer's default: loopback, any free port
RETIRED_MODE = (
    "ESCHER_MODE is no longer read: set ESCHER_ZENOH_MODE (client, peer or router) for the "
    "Zenoh session, and ESCHER_FEL_MODE (held, linear, adaptive, fixed) for the controllers' "
    "mode in the stack files; then unset ESCHER_MODE")

Mode = Literal["client", "peer", "router"]


def _split(value: str | None) -> list[str]:
    return [part.strip() for part in (value or "").split(",") if part.strip()]


_QUEUE = "transport/link/tx/queue/"


def _congestion(mode: str) -> dict[str, object]:
    """Every publisher drops instead of blocking (see :class:`escher.bus.ZenohBus`); these
    make a drop towards a reader that keeps up, or lags only briefly, unlikely. Each
    link's data queue holds 16 batches (1 MiB, three camera frames) instead of 2. The
    router waits up to 100 ms for room towards a reader before it drops (Zenoh: 1 ms,
    50 ms for a fragmented message), so a recorder that lags for a moment loses nothing;
    a reader that stops reading costs that wait once, after which Zenoh drops towards it
    at once until it reads again. A session waits longer towards its router (250 ms, a
    fragmented message 1 s), so that the router's wait never makes a publisher drop for
    every reader."""
    entries: dict[str, object] = {_QUEUE + "size/data": 16}
    wait, fragments = (100_000, 100_000) if mode == "router" else (250_000, 1_000_000)
    entries[_QUEUE + "congestion_control/drop/wait_before_drop"] = wait
    entries[_QUEUE + "congestion_control/drop/max_wait_before_drop_fragments"] = fragments
    return entries


class ZenohSettings(BaseModel):
    """How to open a Zenoh session."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    mode: Mode = "client"
    # None: the mode's default (a client connects to the local router; a router or peer
    # connects nowhere).
    connect: list[str] | None = None
    listen: list[str] = Field(default_factory=list)
    multicast_scouting: bool = False
    # How long a client's open waits for its router (ms); the router may still be starting.
    connect_timeout_ms: int = Field(15_000, ge=-1)
    config_file: Path | None = None
    # Extra raw Zenoh config entries (key path -> JSON-serialisable value), applied last.
    extra: dict[str, object] = Field(default_factory=dict)

    @field_validator("connect", "listen")
    @classmethod
    def _endpoints_have_protocol(cls, value: list[str] | None) -> list[str] | None:
        for endpoint in value or []:
            proto, sep, addr = endpoint.partition("/")
            if not sep or not proto or not addr:
                raise ValueError(
                    f"endpoint {endpoint!r} is not of the form PROTOCOL/ADDRESS:PORT "
                    "(for example tcp/127.0.0.1:7447)"
                )
        return value

    @classmethod
    def from_env(cls, env: dict[str, str] | None = None, **overrides: object) -> "ZenohSettings":
        """Settings from ``ESCHER_*`` variables, then ``overrides`` (None values ignored)."""
        env = dict(os.environ if env is None else env)
        values: dict[str, object] = {}
        if "ESCHER_MODE" in env:
            raise ConfigError(RETIRED_MODE)
        if "ESCHER_ZENOH_MODE" in env:
            values["mode"] = env["ESCHER_ZENOH_MODE"]
        if "ESCHER_CONNECT" in env:
            values["connect"] = _split(env["ESCHER_CONNECT"])
        if "ESCHER_LISTEN" in env:
            values["listen"] = _split(env["ESCHER_LISTEN"])
        if env.get("ESCHER_ZENOH_CONFIG"):
            values["config_file"] = env["ESCHER_ZENOH_CONFIG"]
        values.update({k: v for k, v in overrides.items() if v is not None})
        try:
            return cls(**values)
        except ValueError as exc:
            raise ConfigError(f"bad Zenoh settings: {exc}") from exc

    @property
    def connect_endpoints(self) -> list[str]:
        if self.connect is not None:
            return list(self.connect)
        return [DEFAULT_ENDPOINT] if self.mode == "client" else []

    def to_zenoh(self) -> zenoh.Config:
        """Build a ``zenoh.Config``. Imported lazily: pure code never imports zenoh."""
        import zenoh

        if self.config_file is not None:
            if not Path(self.config_file).is_file():
                raise ConfigError(f"Zenoh config file {self.config_file} does not exist")
            conf = zenoh.Config.from_file(str(self.config_file))
        else:
            conf = zenoh.Config()
        entries: dict[str, object] = {
            "mode": self.mode,
            "scouting/multicast/enabled": self.multicast_scouting,
        }
        if self.connect_endpoints:
            entries["connect/endpoints"] = self.connect_endpoints
            entries["connect/timeout_ms"] = self.connect_timeout_ms
            entries["connect/retry"] = {
                "period_init_ms": 100, "period_max_ms": 1000, "period_increase_factor": 2,
            }
        if self.listen or (self.mode != "client" and self.config_file is None):
            # A router or peer listens on every interface unless told otherwise: default to
            # loopback (a config file's own listen endpoints stand unless --listen is given).
            default = DEFAULT_ENDPOINT if self.mode == "router" else PEER_LISTEN
            entries["listen/endpoints"] = list(self.listen) or [default]
        if self.mode == "router":
            entries["adminspace/enabled"] = True
        entries.update(_congestion(self.mode))
        entries.update(self.extra)
        for key, value in entries.items():
            try:
                conf.insert_json5(key, json.dumps(value))
            except Exception as exc:  # zenoh raises its own ZError on unknown keys
                raise ConfigError(f"Zenoh config entry {key}={value!r} refused: {exc}") from exc
        return conf

    def open(self) -> zenoh.Session:
        """Open a Zenoh session (the caller closes it)."""
        import zenoh

        try:
            return zenoh.open(self.to_zenoh())
        except ConfigError:
            raise
        except Exception as exc:
            raise ConfigError(
                f"could not open a Zenoh {self.mode} session (connect={self.connect_endpoints}, "
                f"listen={self.listen}): {exc}"
            ) from exc
