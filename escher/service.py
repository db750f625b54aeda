"""Run one service as a process: parse its arguments, open the bus, spin, close.

Every registered service (:mod:`escher.spec`) names a module that provides::

    def add_arguments(parser: argparse.ArgumentParser) -> None   # its own flags
    def run(node: Node, args: argparse.Namespace) -> int          # wire the core, spin
    def check_arguments(args: argparse.Namespace) -> None         # optional: ConfigError = exit 2

and gets the common flags below. The node's name is the spec's identity for the instance
the flags choose (``--joint`` or ``--eye``), or its name flag's (a recorder's
``--name``). ``run`` returns the exit code; the runner always closes the node
(withdrawing its liveliness token) on the way out, on SIGTERM too.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import sys
from types import ModuleType

from escher.bus import ZenohBus
from escher.errors import ConfigError, EscherError
from escher.node import Node, install_signal_handlers
from escher.schemas import keys
from escher.spec import INSTANCES, REGISTRY, ServiceSpec
from escher.zconf import ZenohSettings


def add_common_arguments(parser: argparse.ArgumentParser) -> None:
    env = os.environ
    group = parser.add_argument_group("bus")
    group.add_argument("--head", default=env.get("ESCHER_HEAD", keys.DEFAULT_HEAD),
                       help="head name: keys live under escher/<head>/ (env ESCHER_HEAD)")
    group.add_argument("--connect", action="append", metavar="ENDPOINT",
                       help="Zenoh endpoint to connect to, repeatable (env ESCHER_CONNECT; "
                            "default tcp/127.0.0.1:7447)")
    group.add_argument("--zenoh-config", metavar="FILE",
                       help="Zenoh JSON5 config file (env ESCHER_ZENOH_CONFIG)")
    group.add_argument("--log-level", default=env.get("ESCHER_LOG_LEVEL", "INFO"),
                       choices=["DEBUG", "INFO", "WARNING", "ERROR"])


def setup_logging(level: str) -> None:
    logging.basicConfig(
        level=getattr(logging, level),
        format="%(asctime)s.%(msecs)03d %(levelname)-7s %(name)s: %(message)s",
        datefmt="%H:%M:%S",
        stream=sys.stderr,
    )


def settings_from_args(args: argparse.Namespace, **overrides: object) -> ZenohSettings:
    return ZenohSettings.from_env(
        None, connect=args.connect, config_file=args.zenoh_config, **overrides
    )


def runnable() -> list[str]:
    """The names ``escher run`` accepts: every registered service with a module."""
    return [spec.name for spec in REGISTRY if spec.module]


def load(name: str) -> ModuleType:
    spec = REGISTRY.get(name)
    if spec.module is None:
        raise ConfigError(f"{name!r} is not started by `escher run`; expected one of {runnable()}")
    return importlib.import_module(spec.module)


def identity(spec: ServiceSpec, args: argparse.Namespace) -> str:
    """The node's name: the spec's for the instance the flags choose (or its name flag's)."""
    if spec.name_flag and getattr(args, spec.name_flag.lstrip("-").replace("-", "_"), None):
        return str(getattr(args, spec.name_flag.lstrip("-").replace("-", "_")))
    value = getattr(args, spec.per, None) if spec.per else None
    return spec.identity(value if spec.per and value in INSTANCES[spec.per] else None)


def build_parser(name: str, module: ModuleType) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog=f"escher run {name}", description=(module.__doc__ or "").strip().splitlines()[0]
    )
    module.add_arguments(parser)
    add_common_arguments(parser)
    return parser


def main(name: str, argv: list[str]) -> int:
    """Entry point of ``escher run NAME ...``."""
    module = load(name)
    args = build_parser(name, module).parse_args(argv)
    setup_logging(args.log_level)
    try:
        keys.check_name(args.head, "head")
        if hasattr(module, "check_arguments"):  # files its flags name, refused before the bus opens
            module.check_arguments(args)
        bus = ZenohBus.open(settings_from_args(args))
    except (ConfigError, ValueError) as exc:
        print(f"escher run {name}: {exc}", file=sys.stderr)
        return 2
    service = identity(REGISTRY.get(name), args)
    token = f"{keys.head_prefix(args.head)}/{keys.alive(service)}"
    if bus.alive(token):
        # Two processes of one name on one head would share its keys (two plants, two
        # clocks; two controllers of a joint writing one checkpoint): the second goes.
        bus.close()
        print(f"escher run {name}: {service} of head {args.head!r} is already alive on this "
              f"router ({token}); stop it first, or give this head another name (--head, "
              "ESCHER_HEAD)", file=sys.stderr)
        return 1
    node = Node(service, args.head, bus)
    install_signal_handlers(node)
    try:
        return int(module.run(node, args) or 0)
    except EscherError as exc:
        node.log.error("%s", exc)
        return 1
    finally:
        node.close()
