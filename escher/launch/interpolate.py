"""Compose-style variable interpolation and ``.env`` files.

The rules are the Compose Specification's, so a stack file means the same to
``escher up`` and to ``docker compose``:

``$VAR`` / ``${VAR}``          the value, or an empty string (with a warning) if unset
``${VAR:-default}``           ``default`` if VAR is unset *or empty*
``${VAR-default}``            ``default`` only if VAR is unset
``${VAR:?message}``           an error if VAR is unset or empty (``?``: only if unset)
``${VAR:+alternative}``       ``alternative`` if VAR is set and non-empty (``+``: if set)
``$$``                        a literal ``$``

Defaults may themselves contain interpolations (``${A:-${B:-x}}``). Only values are
interpolated, never mapping keys, as in Compose.
"""

from __future__ import annotations

import re
import warnings
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from escher.errors import StackError

_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")
_OPERATORS = (":-", ":?", ":+", "-", "?", "+")


class UnsetVariableWarning(UserWarning):
    """A stack file refers to a variable that is not set; it became an empty string."""


def _closing_brace(text: str, start: int) -> int:
    """Index of the ``}`` that closes the ``${`` whose body starts at ``start``."""
    depth = 1
    i = start
    while i < len(text):
        if text.startswith("$$", i):
            i += 2
            continue
        if text.startswith("${", i):
            depth += 1
            i += 2
            continue
        if text[i] == "}":
            depth -= 1
            if depth == 0:
                return i
        i += 1
    raise StackError(f"unterminated '${{' in {text!r}: every '${{' needs a closing '}}'")


def _substitute(body: str, env: Mapping[str, str], where: str) -> str:
    match = _NAME.match(body)
    if not match:
        raise StackError(f"{where}: invalid interpolation '${{{body}}}': expected ${{NAME}}, "
                         "${NAME:-default}, ${NAME-default}, ${NAME:?error} or ${NAME:+alt}")
    name, rest = match.group(0), body[match.end():]
    value = env.get(name)
    if not rest:
        return _plain(name, value, where)
    for op in _OPERATORS:
        if rest.startswith(op):
            arg = rest[len(op):]
            break
    else:
        raise StackError(f"{where}: invalid interpolation '${{{body}}}': after {name} expected "
                         "one of ':-', '-', ':?', '?', ':+', '+'")
    empty_counts = op.startswith(":")
    is_set = value is not None and (value != "" or not empty_counts)
    kind = op[-1]
    if kind == "-":
        return value if is_set else interpolate(arg, env, where)  # type: ignore[return-value]
    if kind == "+":
        return interpolate(arg, env, where) if is_set else ""
    if not is_set:  # kind == "?"
        detail = interpolate(arg, env, where) or "required variable is not set"
        raise StackError(f"{where}: variable {name} is required: {detail}")
    return value  # type: ignore[return-value]


def _plain(name: str, value: str | None, where: str) -> str:
    if value is None:
        warnings.warn(f"{where}: variable {name} is not set; using an empty string",
                      UnsetVariableWarning, stacklevel=2)
        return ""
    return value


def interpolate(text: str, env: Mapping[str, str], where: str = "stack file") -> str:
    """Return ``text`` with every ``$`` expression replaced from ``env``."""
    out: list[str] = []
    i = 0
    while i < len(text):
        ch = text[i]
        if ch != "$":
            out.append(ch)
            i += 1
            continue
        nxt = text[i + 1] if i + 1 < len(text) else ""
        if nxt == "$":
            out.append("$")
            i += 2
        elif nxt == "{":
            end = _closing_brace(text, i + 2)
            out.append(_substitute(text[i + 2:end], env, where))
            i = end + 1
        elif match := _NAME.match(text, i + 1):
            out.append(_plain(match.group(0), env.get(match.group(0)), where))
            i = match.end()
        else:
            out.append("$")
            i += 1
    return "".join(out)


def interpolate_tree(node: Any, env: Mapping[str, str], where: str = "") -> Any:
    """Interpolate every string value in a parsed YAML tree (keys are left alone)."""
    if isinstance(node, str):
        return interpolate(node, env, where or "stack file")
    if isinstance(node, dict):
        return {k: interpolate_tree(v, env, f"{where}.{k}" if where else str(k))
                for k, v in node.items()}
    if isinstance(node, list):
        return [interpolate_tree(v, env, f"{where}[{i}]") for i, v in enumerate(node)]
    return node


def read_env_file(path: Path) -> dict[str, str]:
    """Parse a Compose ``.env`` file: ``KEY=VALUE`` lines, ``#`` comments, optional quotes.

    Single-quoted values are literal; double-quoted values understand ``\\n`` and ``\\"``;
    unquoted values lose a trailing `` # comment``. ``export KEY=VALUE`` is accepted.
    """
    values: dict[str, str] = {}
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except OSError as exc:
        raise StackError(f"cannot read environment file {path}: {exc.strerror}") from exc
    for number, raw in enumerate(lines, start=1):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        if line.startswith("export "):
            line = line[len("export "):].lstrip()
        key, sep, value = line.partition("=")
        key = key.strip()
        if not sep or not _NAME.fullmatch(key):
            raise StackError(f"{path}:{number}: expected KEY=VALUE, got {raw!r}")
        value = value.strip()
        if len(value) >= 2 and value[0] == value[-1] == "'":
            value = value[1:-1]
        elif len(value) >= 2 and value[0] == value[-1] == '"':
            value = value[1:-1].replace("\\n", "\n").replace('\\"', '"')
        elif " #" in value:
            value = value.split(" #", 1)[0].rstrip()
        values[key] = value
    return values
