"""A service's parameters as one pydantic model: its command-line flags and its run-time
changes are derived from the model, so a default, a bound or a choice is written once.

- :func:`add_flags` adds ``--field-name`` flags for some of the model's fields: the type,
  the choices (a ``Literal``), on/off (a ``bool``) and the help (the field's description
  and the model's default) come from the field;
- :func:`from_flags` collects the flags that were given (the rest keep the model's default);
- :func:`updated` applies a run-time change (``escher config NAME --set k=v``): unknown
  names, names that are not settable and values the model refuses are one ``ValueError``
  naming what was expected, and nothing changes.
"""

from __future__ import annotations

import argparse
import types
from collections.abc import Iterable, Mapping
from typing import Any, Literal, TypeVar, Union, get_args, get_origin

from pydantic import BaseModel, ValidationError

M = TypeVar("M", bound=BaseModel)


def _flag(name: str) -> str:
    return "--" + name.replace("_", "-")


def _base(annotation: Any) -> Any:
    """``X | None`` → ``X``."""
    if get_origin(annotation) in (Union, types.UnionType):
        args = [a for a in get_args(annotation) if a is not type(None)]
        if len(args) == 1:
            return args[0]
    return annotation


def add_flags(parser: argparse.ArgumentParser | argparse._ArgumentGroup, model: type[BaseModel],
              names: Iterable[str], flags: Mapping[str, str] | None = None) -> None:
    """One flag per field in ``names`` (``flags`` renames some: field -> flag)."""
    for name in names:
        info = model.model_fields[name]
        kind = _base(info.annotation)
        default = info.get_default(call_default_factory=True)
        text = info.description or name.replace("_", " ")
        if default is not None:
            shown = ("on" if default else "off") if isinstance(default, bool) else f"{default:g}" \
                if isinstance(default, float) else str(default)
            text = f"{text} (default {shown})"
        options: dict[str, Any] = {"dest": name, "default": None, "help": text}
        if kind is bool:
            options["action"] = argparse.BooleanOptionalAction
        elif get_origin(kind) is Literal:
            options["choices"] = list(get_args(kind))
        elif kind in (int, float, str):
            options["type"] = kind
        else:
            raise TypeError(f"{model.__name__}.{name}: no flag for a {kind!r}")
        parser.add_argument((flags or {}).get(name, _flag(name)), **options)


def from_flags(args: argparse.Namespace, names: Iterable[str]) -> dict[str, Any]:
    """The values of the flags that were given."""
    return {name: getattr(args, name) for name in names if getattr(args, name, None) is not None}


def updated(current: M, changes: Mapping[str, object], settable: Iterable[str]) -> M:
    """``current`` with ``changes`` applied and validated together (see the module's doc)."""
    fields = type(current).model_fields
    allowed = list(settable)
    unknown = sorted(set(changes) - set(fields))
    if unknown:
        raise ValueError(f"unknown parameters {unknown}; settable: {allowed}")
    fixed = sorted(set(changes) - set(allowed))
    if fixed:
        raise ValueError(f"parameters {fixed} cannot change at run time; settable: {allowed}")
    try:
        named = {fields[k].alias or k: v for k, v in changes.items()}
        return type(current).model_validate({**current.model_dump(by_alias=True), **named})
    except ValidationError as exc:
        raise ValueError("; ".join(f"{'.'.join(map(str, e['loc'])) or 'value'}: "
                                   f"{e['msg'].removeprefix('Value error, ')}" for e in exc.errors())) from exc
