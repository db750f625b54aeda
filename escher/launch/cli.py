"""``escher up | down | ps | stop | start | restart | logs``: the launcher's command line, docker-compose style.

:func:`register` adds the sub-commands to any argparse ``subparsers`` object; each sets
``func(args) -> int``. Errors in the user's input (a bad stack file, an unknown service)
print one line and return 2, never a traceback.
"""

from __future__ import annotations

import argparse
import os
import select
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

from escher.errors import EscherError
from escher.launch.control import control, down, launcher_alive, logs, ps, resolve_paths
from escher.launch.process import keep_niceness
from escher.launch.stack import Stack, load_stack
from escher.launch.state import StatePaths
from escher.launch.supervisor import Supervisor, UpOptions

Handler = Callable[[argparse.Namespace], int]


def _guard(func: Handler) -> Handler:
    """Turn an EscherError into one line on stderr and exit code 2."""

    def run(args: argparse.Namespace) -> int:
        try:
            return func(args)
        except EscherError as exc:
            sys.stderr.write(f"escher: error: {exc}\n")
            return 2

    run.__doc__ = func.__doc__
    return run


def _load(args: argparse.Namespace) -> Stack:
    if getattr(args, "router", None):
        # The file reads the router's address as ${ESCHER_ROUTER}; children inherit it.
        proto, sep, addr = args.router.partition("/")
        if not (proto and sep and addr):
            raise EscherError(f"--router {args.router!r}: expected PROTOCOL/ADDRESS:PORT, "
                              "for example tcp/192.168.1.10:7447")
        os.environ["ESCHER_ROUTER"] = args.router
    stack = load_stack(args.file, project=args.project_name, host=args.host)
    for note in stack.warnings:
        sys.stderr.write(f"escher: warning: {note}\n")
    return stack


def _options(args: argparse.Namespace) -> UpOptions:
    return UpOptions(services=list(args.services), profiles=list(args.profile or []),
                     abort_on_exit=args.abort_on_container_exit,
                     exit_code_from=args.exit_code_from, shutdown_timeout=args.timeout,
                     wait_timeout=args.wait_timeout, ready_fd=args.ready_fd)


def cmd_up(args: argparse.Namespace) -> int:
    """Start the stack; in the foreground, supervise it until Ctrl-C or SIGTERM."""
    if args.detach and (args.abort_on_container_exit or args.exit_code_from):
        raise EscherError("--detach cannot be combined with --abort-on-container-exit or "
                          "--exit-code-from (they need a foreground launcher)")
    stack = _load(args)
    paths = StatePaths(stack.state_dir())
    previous = paths.read()
    if previous is not None and previous.launcher_pid != os.getpid() and \
            launcher_alive(previous):
        raise EscherError(f"stack {stack.name} is already up (launcher pid "
                          f"{previous.launcher_pid}, file {previous.file}); `escher down "
                          f"{previous.file}` stops it, or start this one under another "
                          "name (-p), port (ESCHER_PORT) and head (ESCHER_HEAD)")
    if args.detach:
        return _detach(args, stack, paths)
    # Two launchers of one project at once (two `up` racing past the check above): the
    # second finds the lock taken. The kernel drops it when the launcher exits.
    lock = paths.lock()
    if lock is None:
        message = f"stack {stack.name} is already up (another launcher holds {paths.root})"
        if args.ready_fd is not None:
            os.write(args.ready_fd, f"error: {message}\n".encode())
        raise EscherError(message)
    try:
        return Supervisor(stack, _options(args), paths).run()
    finally:
        os.close(lock)


def _detach(args: argparse.Namespace, stack: Stack, paths: StatePaths) -> int:
    """Re-exec this launcher in a new session and wait for its "ready" on a pipe."""
    read_fd, write_fd = os.pipe()
    # Services right after the file: argparse takes positionals only before the options.
    argv = [sys.executable, "-m", "escher.launch", "up", str(stack.path), *args.services,
            "--ready-fd", str(write_fd), "-p", stack.name]
    if stack.host is not None:
        argv += ["--host", stack.host]
    for flag, value in (("--timeout", args.timeout), ("--wait-timeout", args.wait_timeout)):
        if value is not None:
            argv += [flag, str(value)]
    for profile in args.profile or []:
        argv += ["--profile", profile]
    paths.root.mkdir(parents=True, exist_ok=True)
    with open(paths.launcher_log, "ab") as log:
        child = subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=log,  # noqa: S603
                                 stderr=subprocess.STDOUT, start_new_session=True,
                                 pass_fds=(write_fd,))
    keep_niceness(child.pid)
    os.close(write_fd)
    limit = (args.wait_timeout or stack.x.health_timeout) * 2 + 30.0
    answer = b""
    deadline = time.monotonic() + limit
    with os.fdopen(read_fd, "rb") as pipe:
        while b"\n" not in answer and time.monotonic() < deadline:
            ready, _, _ = select.select([pipe], [], [], deadline - time.monotonic())
            chunk = os.read(pipe.fileno(), 4096) if ready else b""
            if not chunk:
                break
            answer += chunk
    text = answer.decode(errors="replace").strip()
    if text == "ready":
        sys.stdout.write(f"stack {stack.name} is up (launcher pid {child.pid}; "
                         f"log {paths.launcher_log})\n")
        return 0
    detail = text.removeprefix("error: ") or "the launcher exited before the stack was ready"
    sys.stderr.write(f"escher: error: {detail}; see {paths.launcher_log}\n")
    return 1


def _target(args: argparse.Namespace, positionals: list[str]) -> tuple[StatePaths, list[str]]:
    """Split ``[FILE] [SERVICE...]``: the first positional is a FILE if it names one."""
    file = None
    if positionals and (positionals[0].endswith((".yaml", ".yml")) or
                        Path(positionals[0]).is_file()):
        file, positionals = positionals[0], positionals[1:]
    return resolve_paths(file, args.project_name, args.host), positionals


def cmd_down(args: argparse.Namespace) -> int:
    """Stop the stack and wait until no process of it is left."""
    paths, extra = _target(args, [args.file] if args.file else [])
    if extra:
        raise EscherError(f"down: {extra[0]!r} is not a stack file")
    return down(paths, args.timeout)


def cmd_ps(args: argparse.Namespace) -> int:
    """List the stack's services."""
    paths, extra = _target(args, [args.file] if args.file else [])
    if extra:
        raise EscherError(f"ps: {extra[0]!r} is not a stack file")
    return ps(paths, args.json)


def resolved(stack: Stack) -> dict[str, object]:
    """The stack as the launcher reads it (``escher stack FILE``, like ``docker compose
    config``): variables interpolated, defaults filled in, health added, the services that
    run here in start order."""
    from escher.launch.graph import start_order

    def kept(value: object) -> object:  # what is set: no nulls, no empty lists or maps
        if isinstance(value, dict):
            return {k: kept(v) for k, v in value.items() if v is not None and v != [] and v != {}}
        return value

    services = {name: kept(stack.services[name].model_dump(mode="json", by_alias=True,
                                                           exclude={"name"}))
                for name in start_order(stack.services) if stack.runs_here(name)}
    head: dict[str, object] = {"name": stack.name}
    if stack.host:
        head["host"] = stack.host
    return {**head, "services": services, "x-escher": kept(stack.x.model_dump(mode="json"))}


def cmd_stack(args: argparse.Namespace) -> int:
    """Print the resolved stack file."""
    import yaml

    stack = _load(args)
    if args.services:
        sys.stdout.write("".join(f"{name}\n" for name in resolved(stack)["services"]))  # type: ignore[attr-defined]
        return 0
    sys.stdout.write(f"# {stack.path}, as `escher up` runs it; state in {stack.state_dir()}\n"
                     + yaml.safe_dump(resolved(stack), sort_keys=False, width=100,
                                    default_flow_style=None))
    return 0


def cmd_control(args: argparse.Namespace) -> int:
    """Stop, start or restart services of a running stack."""
    paths, services = _target(args, list(args.args))
    return control(paths, args.command, services, args.wait_timeout)


def cmd_logs(args: argparse.Namespace) -> int:
    """Print services' logs."""
    paths, services = _target(args, list(args.args))
    return logs(paths, services, args.follow, args.tail, prefix=not args.no_log_prefix)


def _project_arg(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("-p", "--project-name", metavar="PROJECT",
                        help="project name (default: the file's top-level name)")
    parser.add_argument("--host", metavar="NAME",
                        help="this machine's host name in a multi-host stack: only the "
                        "services with x-escher.host NAME run here")


UP_DESCRIPTION = ("Start the services of a Compose-format stack file as child processes, in "
                  "dependency order.")


def _add_up_arguments(up: argparse.ArgumentParser) -> None:
    up.add_argument("file", metavar="FILE", help="stack file (Compose format)")
    up.add_argument("services", metavar="SERVICE", nargs="*",
                    help="start only these (and what they depend on)")
    _project_arg(up)
    up.add_argument("-d", "--detach", action="store_true",
                    help="run in the background; return once services are started/healthy")
    up.add_argument("--abort-on-container-exit", action="store_true",
                    help="stop the whole stack when any service exits")
    up.add_argument("--exit-code-from", metavar="SERVICE",
                    help="return SERVICE's exit code (implies --abort-on-container-exit)")
    up.add_argument("-t", "--timeout", type=float, metavar="SECONDS",
                    help="shutdown grace period, overriding every stop_grace_period")
    up.add_argument("--wait-timeout", type=float, metavar="SECONDS",
                    help="how long a service may take to become healthy (default: "
                    "x-escher.health_timeout, 30 s)")
    up.add_argument("--profile", action="append", metavar="NAME",
                    help="enable services of this profile (repeatable)")
    up.add_argument("--router", metavar="ENDPOINT",
                    help="the stack's router, for example tcp/192.168.1.10:7447 (sets "
                    "ESCHER_ROUTER, which multi-host stack files read)")
    up.add_argument("--ready-fd", type=int, help=argparse.SUPPRESS)


def run_up(argv: list[str]) -> int:
    """``escher up ARGS``, with options and service names in any order, as in compose
    (``up FILE -d plant``): argparse alone takes positionals only before the options."""
    parser = argparse.ArgumentParser(prog="escher up", description=UP_DESCRIPTION)
    _add_up_arguments(parser)
    return int(_guard(cmd_up)(parser.parse_intermixed_args(argv)))


# Sub-commands whose positionals may come after their options (`logs FILE -f plant`, as in
# compose): argparse takes positionals only before the options unless parsed intermixed.
INTERMIXED: dict[str, argparse.ArgumentParser] = {}


def parse_intermixed(verb: str, argv: list[str]) -> argparse.Namespace:
    """Parse ``escher VERB ARGV`` for one of :data:`INTERMIXED` (registered first)."""
    args = INTERMIXED[verb].parse_intermixed_args(argv)
    args.command = verb
    return args


def register(subparsers: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    """Add ``up``, ``down``, ``ps``, ``stop``, ``start``, ``restart`` and ``logs`` to an
    argparse sub-command set."""
    up = subparsers.add_parser("up", help="start a stack (compose file) of services",
                               description=UP_DESCRIPTION)
    _add_up_arguments(up)
    up.set_defaults(func=_guard(cmd_up))

    dn = subparsers.add_parser("down", help="stop a stack started by `escher up`")
    dn.add_argument("file", metavar="FILE", nargs="?", help="stack file")
    _project_arg(dn)
    dn.add_argument("-t", "--timeout", type=float, metavar="SECONDS",
                    help="grace period before SIGKILL for leftover process groups")
    dn.set_defaults(func=_guard(cmd_down))

    pl = subparsers.add_parser("ps", help="list a stack's services")
    pl.add_argument("file", metavar="FILE", nargs="?", help="stack file")
    _project_arg(pl)
    pl.add_argument("--json", action="store_true", help="machine-readable output")
    pl.set_defaults(func=_guard(cmd_ps))

    st = subparsers.add_parser(
        "stack", help="print a stack file as `escher up` reads it (like docker compose config)",
        description="Print FILE resolved: variables interpolated, every default and the "
        "services' health filled in, the services that run here in start order; a file "
        "`escher up` would refuse is refused the same way.")
    st.add_argument("file", metavar="FILE", help="stack file (Compose format)")
    _project_arg(st)
    st.add_argument("--services", action="store_true", help="only the services' names, in start order")
    st.add_argument("--router", metavar="ENDPOINT", help="as for `escher up` (sets ESCHER_ROUTER)")
    st.set_defaults(func=_guard(cmd_stack))

    for verb, what in (("stop", "stop services of a running stack (they stay stopped)"),
                       ("start", "start stopped services of a running stack again"),
                       ("restart", "restart services of a running stack")):
        cp = subparsers.add_parser(verb, help=f"{what} (like docker compose {verb})",
                                   usage=f"escher {verb} [-p PROJECT] [FILE] SERVICE...",
                                   description=f"{what[0].upper()}{what[1:]}, one by one, through "
                                   "its launcher (`escher up`); the rest of the stack goes on.")
        cp.add_argument("args", metavar="[FILE] SERVICE", nargs="*")
        _project_arg(cp)
        cp.add_argument("--wait-timeout", type=float, default=60.0, metavar="SECONDS",
                        help="how long a started service may take to be running, and healthy "
                        "if it has a healthcheck (default 60)")
        cp.set_defaults(func=_guard(cmd_control))
        INTERMIXED[verb] = cp

    lg = subparsers.add_parser("logs", help="show a stack's service logs",
                               usage="escher logs [-p PROJECT] [FILE] [SERVICE...] [-f] "
                               "[--tail N] [--no-log-prefix]")
    lg.add_argument("args", metavar="[FILE] SERVICE", nargs="*")
    _project_arg(lg)
    lg.add_argument("-f", "--follow", action="store_true", help="keep printing new lines")
    lg.add_argument("-n", "--tail", type=int, metavar="N", help="only the last N lines")
    lg.add_argument("--no-log-prefix", action="store_true", help="print lines without "
                    "the 'name | ' prefix")
    lg.set_defaults(func=_guard(cmd_logs))
    INTERMIXED["logs"] = lg


def main(argv: list[str] | None = None) -> int:
    """Stand-alone entry (``python -m escher.launch``), used by ``up -d`` to re-exec."""
    argv = sys.argv[1:] if argv is None else argv
    if argv and argv[0] == "up":
        return run_up(argv[1:])
    parser = argparse.ArgumentParser(prog="escher")
    register(parser.add_subparsers(dest="command", required=True))
    args = parse_intermixed(argv[0], argv[1:]) if argv and argv[0] in INTERMIXED else \
        parser.parse_args(argv)
    return int(args.func(args))
