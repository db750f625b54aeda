"""The ``view`` sub-command's surface: flags, defaults, and one-line errors for bad input."""

from __future__ import annotations

import argparse
from pathlib import Path

import pytest

from escher.errors import EscherError
from escher.services.view.cli import cmd_view, register


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="escher")
    register(parser.add_subparsers(dest="command", required=True))
    return parser


def test_defaults_bind_loopback_on_foxglove_s_port() -> None:
    args = _parser().parse_args(["view"])
    assert args.func is cmd_view
    assert (args.host, args.port, args.png, args.once, args.duration) == ("127.0.0.1", 8765, None, False, None)
    assert args.every == 1.0 and args.window == 10.0


def test_flags_parse() -> None:
    args = _parser().parse_args(["view", "--head", "h1", "--connect", "tcp/127.0.0.1:9", "--port", "0",
                                 "--png", "out", "--every", "2.5", "--once", "--duration", "3"])
    assert (args.head, args.connect, args.port, args.png, args.every, args.once, args.duration) == \
        ("h1", ["tcp/127.0.0.1:9"], 0, Path("out"), 2.5, True, 3.0)


@pytest.mark.parametrize("argv", [["--port", "70000"], ["--every", "0"], ["--duration", "-1"], ["--port", "x"]])
def test_bad_numbers_are_refused_by_the_parser(argv: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        _parser().parse_args(["view", *argv])
    assert "expected" in capsys.readouterr().err


@pytest.mark.parametrize("argv, message", [
    (["--once"], "--once writes PNGs and needs --png"),
    (["--no-server"], "--no-server needs --png"),
    (["--head", "a/b"], "head"),
])
def test_bad_combinations_are_one_line_errors(argv: list[str], message: str) -> None:
    args = _parser().parse_args(["view", *argv])
    with pytest.raises(EscherError, match=message):
        cmd_view(args)
