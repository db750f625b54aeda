"""A head description: lens constants, geometry, joint limits, speeds and rates, as one file.

A description is a YAML or JSON mapping with up to three keys, each optional (what is
left out takes ESCHeR's default, so ``{}`` is ESCHeR's head)::

    name: wide_baseline           # a label for logs and reports
    lens:                          # escher.services.optics.lens.LensModel
      magnification: 7.7
      theta0_deg: 2.5
      ...
    head:                          # escher.services.optics.kinematics.HeadConfig
      baseline: 0.12
      limits:                      # if given: all four joints, every field
        pan: {lower_deg: -90, upper_deg: 90, max_speed_deg_s: 200, max_torque_nm: 20}
        ...

``deploy/heads/escher.yaml`` spells out every default. Unknown keys are refused, as are
values out of range; :func:`load_head` says so in one line that names the file and the
field (:class:`HeadFileError`, a :class:`~escher.errors.ConfigError`).

Where a head can be named (a scenario, an experiment run) it is a :data:`HeadSource`:
a path to such a file, or the description inline.
"""

from __future__ import annotations

import json
from pathlib import Path

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from escher.errors import ConfigError

from .kinematics import HeadConfig
from .lens import LensModel


class HeadFileError(ConfigError):
    """A head description file that cannot be read or is not a valid description (one line)."""


class HeadDescription(BaseModel):
    """The lens and the head of one robot head (defaults: ESCHeR's)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    name: str = Field("escher", description="a label for logs and reports")
    lens: LensModel = Field(default_factory=LensModel, description="the lens constants (the real optics)")
    head: HeadConfig = Field(default_factory=HeadConfig,
                             description="geometry, joint limits and speeds, servo and frame rates")

    @classmethod
    def from_file(cls, path: str | Path) -> "HeadDescription":
        """The description in ``path`` (``.json``: JSON, anything else: YAML); see :func:`load_head`."""
        return load_head(path)


#: A head named where one can be: a description file's path, or the description inline.
HeadSource = str | HeadDescription

_MAX_ERRORS = 3


def _validation_line(exc: ValidationError) -> str:
    parts = []
    for err in exc.errors()[:_MAX_ERRORS]:
        field = ".".join(str(x) for x in err["loc"]) or "(the whole file)"
        parts.append(f"{field}: {err['msg']}")
    more = len(exc.errors()) - _MAX_ERRORS
    if more > 0:
        parts.append(f"and {more} more")
    return " ".join("; ".join(parts).split())  # one line, whatever the messages hold


def _yaml_line(exc: yaml.YAMLError) -> str:
    mark = getattr(exc, "problem_mark", None)
    problem = getattr(exc, "problem", None) or str(exc)
    where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
    return " ".join(f"not valid YAML: {problem}{where}".split())


def load_head(path: str | Path) -> HeadDescription:
    """Read and validate a head description file; :class:`HeadFileError` (one line) if it is not one."""
    p = Path(path)
    try:
        text = p.read_text()
    except FileNotFoundError:
        raise HeadFileError(f"head file {p}: does not exist") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise HeadFileError(f"head file {p}: cannot be read ({type(exc).__name__}: {exc})") from None
    try:
        data = json.loads(text) if p.suffix.lower() == ".json" else yaml.safe_load(text)
    except json.JSONDecodeError as exc:
        raise HeadFileError(f"head file {p}: not valid JSON: {exc}") from None
    except yaml.YAMLError as exc:
        raise HeadFileError(f"head file {p}: {_yaml_line(exc)}") from None
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise HeadFileError(f"head file {p}: expected a mapping with name, lens and head, "
                            f"got a {type(data).__name__}")
    try:
        return HeadDescription.model_validate(data)
    except ValidationError as exc:
        raise HeadFileError(f"head file {p}: {_validation_line(exc)}") from None


def resolve_head(source: HeadSource | None, base: Path | None = None) -> HeadDescription:
    """The description ``source`` names: itself if inline, the file it names (relative to
    ``base``, else the current folder) if a path, ESCHeR's head if None."""
    if source is None:
        return HeadDescription()
    if isinstance(source, HeadDescription):
        return source
    path = Path(source)
    if base is not None and not path.is_absolute():
        path = base / path
    return load_head(path)
