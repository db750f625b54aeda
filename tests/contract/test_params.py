"""escher.params: a parameters model gives its flags and its run-time changes, so that a
default, a bound or a choice is written once (in the model)."""

from __future__ import annotations

import argparse
from typing import Literal

import pytest
from pydantic import BaseModel, ConfigDict, Field

from escher.params import add_flags, from_flags, updated


class Params(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)

    gain: float = Field(3e-4, ge=0, le=1, description="reflex gain")
    hidden: int = Field(12, ge=1)
    learner: Literal["paper", "radial"] = Field("paper", description="the inverse model")
    predict: bool | None = Field(None, description="lead a moving target")
    copy_: bool = Field(True, alias="copy", description="efference copy")


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="t", exit_on_error=False)
    add_flags(parser, Params, ("gain", "hidden", "learner", "predict"), flags={"predict": "--lead"})
    return parser


def test_flags_take_their_type_choices_and_default_from_the_model():
    parser = _parser()
    text = parser.format_help()
    assert "reflex gain (default 0.0003)" in text and "(default 12)" in text
    assert "{paper,radial}" in text and "--lead, --no-lead" in text
    args = parser.parse_args(["--gain", "0.001", "--learner", "radial", "--no-lead"])
    assert from_flags(args, ("gain", "hidden", "learner", "predict")) == {
        "gain": 0.001, "learner": "radial", "predict": False}  # hidden: not given, the model's default
    assert Params(**from_flags(args, ("gain", "hidden", "learner", "predict"))).hidden == 12
    with pytest.raises(argparse.ArgumentError):
        parser.parse_args(["--learner", "other"])


def test_a_run_time_change_is_checked_against_the_model_and_what_is_settable():
    current = Params()
    assert updated(current, {"gain": 0.01}, ("gain",)).gain == 0.01
    with pytest.raises(ValueError, match=r"unknown parameters \['gian'\]; settable: \['gain'\]"):
        updated(current, {"gian": 0.01}, ("gain",))
    with pytest.raises(ValueError, match=r"\['hidden'\] cannot change at run time"):
        updated(current, {"hidden": 3}, ("gain",))
    with pytest.raises(ValueError, match="gain: Input should be less than or equal to 1"):
        updated(current, {"gain": 5.0}, ("gain",))
    with pytest.raises(ValueError, match="gain: Input should be a valid number"):
        updated(current, {"gain": "0.5"}, ("gain",))  # strict: no number from text
    assert current == Params()  # refused changes change nothing
