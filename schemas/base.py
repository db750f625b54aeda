"""The base of every escher message: strict, flat, finite, named and versioned.

Each message class sets two class variables, ``SCHEMA`` (a dotted name such as
``escher.JointState``) and ``VERSION`` (an integer bumped when a field is added).
Both travel in every payload as the fields ``schema`` and ``version``, so a reader
(the recorder, ``escher echo``, a later version of a service) can tell what a payload
is without knowing the key it came on.

Compatibility rule: a later version may only *add* fields, each with a default, so a
reader of version N accepts every payload of versions 1..N. A payload whose version is
newer than the reader's is rejected with a clear reason (it may carry fields the
reader would silently drop).
"""

from __future__ import annotations

from typing import Any, ClassVar

from pydantic import BaseModel, ConfigDict, Field, model_validator


class Message(BaseModel):
    """Base class: subclasses set ``SCHEMA`` and ``VERSION``."""

    model_config = ConfigDict(
        extra="forbid",
        allow_inf_nan=False,
        frozen=True,
        populate_by_name=True,
        # Not built when the class is made: __pydantic_init_subclass__ builds it once,
        # after setting its defaults (built then rebuilt cost every process ~50 ms at
        # import). It still builds at import, not on first use: pydantic's lazy build is
        # not safe when two threads (two subscriptions' callbacks) first use a class at once.
        defer_build=True,
        strict=True,  # no "1.5" for a float, no 1 for a bool; tuples opt out (JSON has lists)
    )

    SCHEMA: ClassVar[str] = ""
    VERSION: ClassVar[int] = 1

    schema_name: str = Field(default="", alias="schema", description="schema name, e.g. escher.JointState")
    version: int = Field(default=0, ge=1, description="schema version of this payload")

    @classmethod
    def __pydantic_init_subclass__(cls, **kwargs: Any) -> None:
        super().__pydantic_init_subclass__(**kwargs)
        if cls.SCHEMA:
            # Make the defaults of the two header fields this class's own, so that the
            # JSON Schema names them and a constructed message carries them.
            cls.model_fields["schema_name"].default = cls.SCHEMA
            cls.model_fields["version"].default = cls.VERSION
            cls.model_rebuild(force=True)

    @model_validator(mode="before")
    @classmethod
    def _check_header(cls, data: Any) -> Any:
        if not isinstance(data, dict) or not cls.SCHEMA:
            return data
        data = dict(data)
        name = data.pop("schema", data.pop("schema_name", cls.SCHEMA))
        if name != cls.SCHEMA:
            raise ValueError(f"schema is {name!r}, expected {cls.SCHEMA!r}")
        version = data.pop("version", cls.VERSION)
        if isinstance(version, bool) or not isinstance(version, int):
            raise ValueError(f"version must be an integer, got {version!r}")
        if version > cls.VERSION:
            raise ValueError(
                f"{cls.SCHEMA} version {version} is newer than this reader's {cls.VERSION}"
            )
        if version < 1:
            raise ValueError(f"version must be at least 1, got {version}")
        data["schema_name"] = name
        data["version"] = version
        return data

    def to_json_bytes(self) -> bytes:
        return self.model_dump_json(by_alias=True).encode()
