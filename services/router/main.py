"""The embedded Zenoh router: a Python session in router mode, so no zenohd is needed.

It routes publications, queries and liveliness between every client of a deployment,
listens on loopback unless told otherwise, and declares the liveliness token
``escher/<head>/alive/router`` once it listens (one per ``--head`` it serves), so a
launcher can wait for it and a lockstep plant can tell when it is gone.
"""

from __future__ import annotations

import argparse
import logging
import os
import signal
import sys
import threading

from escher.errors import ConfigError
from escher.schemas import keys
from escher.zconf import DEFAULT_ENDPOINT, ZenohSettings

log = logging.getLogger("escher.router")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--listen", action="append", metavar="ENDPOINT",
                        help=f"endpoint to listen on, repeatable (env ESCHER_LISTEN; default {DEFAULT_ENDPOINT})")
    parser.add_argument("--connect", action="append", metavar="ENDPOINT",
                        help="another router to connect to, repeatable")
    parser.add_argument("--zenoh-config", metavar="FILE",
                        help="Zenoh JSON5 config file (TLS, authentication, access control)")
    parser.add_argument("--head", action="append", metavar="HEAD",
                        help="head whose alive/router token to declare, repeatable: one for "
                        "each head this router serves (default env ESCHER_HEAD, or 'head')")
    parser.add_argument("--log-level", default=os.environ.get("ESCHER_LOG_LEVEL", "INFO"),
                        choices=["DEBUG", "INFO", "WARNING", "ERROR"])


def main(argv: list[str]) -> int:
    from escher.service import setup_logging

    parser = argparse.ArgumentParser(prog="escher router", description=__doc__.strip().splitlines()[0])
    add_arguments(parser)
    args = parser.parse_args(argv)
    setup_logging(args.log_level)
    env = dict(os.environ)
    env.pop("ESCHER_CONNECT", None)  # the services' endpoint is not the router's upstream
    try:
        heads = list(dict.fromkeys(args.head or [os.environ.get("ESCHER_HEAD", "head")]))
        for head in heads:
            keys.check_name(head, "head")
        settings = ZenohSettings.from_env(
            env, mode="router", listen=args.listen, connect=args.connect or [],
            config_file=args.zenoh_config,
        )
        session = settings.open()
    except (ConfigError, ValueError) as exc:
        print(f"escher router: {exc}", file=sys.stderr)
        return 2
    stop = threading.Event()
    for signum in (signal.SIGTERM, signal.SIGINT):
        signal.signal(signum, lambda *_: stop.set())
    # Each head's plant watches its own escher/<head>/alive/router (the lockstep clock
    # holds while it is gone), so a router shared by several heads declares one for each.
    tokens = [session.liveliness().declare_token(f"{keys.head_prefix(head)}/{keys.alive('router')}")
              for head in heads]
    log.info("routing on %s", ", ".join(settings.listen or [DEFAULT_ENDPOINT]))
    try:
        while not stop.wait(0.2):
            pass
    finally:
        for token in tokens:
            token.undeclare()
        session.close()
    log.info("stopped")
    return 0
