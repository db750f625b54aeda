"""Bytes on the wire.

Ordinary messages are their JSON. A message with a binary payload (a :class:`Frame`)
is an envelope: ``b"ESCB"``, a little-endian u32 header length, the header as JSON
(the message without its bytes), then the raw bytes. A payload therefore names its own
schema either way, and :func:`decode_any` can read anything escher publishes.
"""

from __future__ import annotations

import json
import struct
from typing import TypeVar

from pydantic import ValidationError

from escher.errors import DecodeError
from escher.schemas.base import Message
from escher.schemas.messages import BY_SCHEMA, Frame

MAGIC = b"ESCB"
_LEN = struct.Struct("<I")
BINARY: tuple[type[Frame], ...] = (Frame,)  # messages with a binary part, ``data``

M = TypeVar("M", bound=Message)


def encode(message: Message) -> bytes:
    header = message.to_json_bytes()
    if isinstance(message, BINARY):
        return b"".join((MAGIC, _LEN.pack(len(header)), header, message.data))
    return header


def _split(payload: bytes) -> tuple[bytes, bytes | None]:
    """(JSON part, binary part or None)."""
    if payload[:4] != MAGIC:
        return payload, None
    if len(payload) < 8:
        raise DecodeError(f"binary envelope truncated: {len(payload)} bytes")
    (n,) = _LEN.unpack_from(payload, 4)
    if 8 + n > len(payload):
        raise DecodeError(f"binary envelope header says {n} bytes, only {len(payload) - 8} follow")
    return payload[8 : 8 + n], payload[8 + n :]


MAX_INT_DIGITS = 20  # an integer's digits (with its sign): every escher integer fits in 19


def _object(pairs: list[tuple[str, object]]) -> dict[str, object]:
    obj = dict(pairs)
    if len(obj) != len(pairs):
        seen: set[str] = set()
        twice = ""
        for twice, _ in pairs:
            if twice in seen:
                break
            seen.add(twice)
        raise DecodeError(f"not JSON: the key {twice[:50]!r} appears twice in an object")
    return obj


def _integer(text: str) -> int:
    if len(text) > MAX_INT_DIGITS:
        raise DecodeError(f"not JSON: an integer of {len(text)} digits (at most {MAX_INT_DIGITS})")
    return int(text)


def _constant(name: str) -> float:
    raise DecodeError(f"not JSON: {name} is not a JSON number")


def strict_json(head: bytes) -> object:
    """Parse the JSON part strictly; every way it can fail is a :class:`DecodeError`.

    Besides malformed text, that is invalid UTF-8, nesting too deep for the parser
    (``RecursionError``), a key twice in one object (which value would count?),
    ``NaN`` and ``Infinity`` (not JSON), and integers longer than any escher field holds
    (refused before they are converted: a 4000-digit one costs real CPU).
    """
    try:
        return json.loads(head, object_pairs_hook=_object, parse_int=_integer, parse_constant=_constant)
    except (ValueError, RecursionError) as exc:  # JSONDecodeError and UnicodeDecodeError are ValueErrors
        raise DecodeError(f"not JSON: {str(exc)[:200]}") from exc


def _reason(exc: ValidationError) -> str:
    parts = []
    for err in exc.errors()[:3]:
        where = ".".join(str(p) for p in err["loc"]) or "message"
        parts.append(f"{where}: {err['msg']}")
    more = f" (+{exc.error_count() - 3} more)" if exc.error_count() > 3 else ""
    return "; ".join(parts) + more


def decode(payload: bytes | bytearray | memoryview, cls: type[M]) -> M:
    """Decode and validate a payload as ``cls``; raise :class:`DecodeError` with the reason."""
    payload = bytes(payload)
    head, blob = _split(payload)
    if (blob is not None) != (cls in BINARY):
        kind = "a binary envelope" if blob is not None else "plain JSON"
        raise DecodeError(f"expected {cls.SCHEMA}, got {kind}")
    data = strict_json(head)
    if not isinstance(data, dict):
        raise DecodeError(f"expected a JSON object, got {type(data).__name__}")
    if blob is not None:
        data["data"] = blob
    try:
        return cls.model_validate(data)
    except ValidationError as exc:
        raise DecodeError(f"invalid {cls.SCHEMA}: {_reason(exc)}") from exc


def schema_of(payload: bytes | bytearray | memoryview) -> str:
    """The schema name a payload claims (without validating the rest)."""
    head, _ = _split(bytes(payload))
    data = strict_json(head)
    schema = data.get("schema") if isinstance(data, dict) else None
    if not isinstance(schema, str):
        raise DecodeError("payload names no schema")
    return schema


def decode_any(payload: bytes | bytearray | memoryview) -> Message:
    """Decode a payload of any known schema (for echo, the recorder, replay)."""
    name = schema_of(payload)
    cls = BY_SCHEMA.get(name)
    if cls is None:
        raise DecodeError(f"unknown schema {name!r}; known: {sorted(BY_SCHEMA)}")
    return decode(payload, cls)
