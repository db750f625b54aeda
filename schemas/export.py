"""JSON Schema of every message, as the recorder embeds them in MCAP files."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from escher.schemas.base import Message
from escher.schemas.messages import MESSAGES, Frame


def json_schema(cls: type[Message]) -> dict[str, Any]:
    """The message's JSON Schema, by alias (``schema``, ``version``), named by its SCHEMA.

    The schema name is a ``const``, so a schema-aware reader can tell types apart. A
    :class:`Frame`'s schema describes its JSON header; its pixels travel beside it.
    """
    schema = cls.model_json_schema(by_alias=True)
    schema["$id"] = f"{cls.SCHEMA}/v{cls.VERSION}"
    schema["title"] = cls.SCHEMA
    props = schema.setdefault("properties", {})
    props["schema"] = {**props.get("schema", {}), "const": cls.SCHEMA}
    if cls is Frame:
        props.pop("data", None)  # the pixels follow the JSON header, they are not a field of it
    return schema


def export(directory: Path) -> list[Path]:
    directory.mkdir(parents=True, exist_ok=True)
    written = []
    for cls in MESSAGES:
        path = directory / f"{cls.SCHEMA}.v{cls.VERSION}.json"
        path.write_text(json.dumps(json_schema(cls), indent=2, sort_keys=True) + "\n")
        written.append(path)
    return written
