"""A prototype plays for a bounded time: at most MAX_PLAYBACK_FRAMES frames in all (its
values times its frames per sample), starting at most that many frames ahead."""

from __future__ import annotations

import pytest
from pydantic import ValidationError

from escher.schemas.codec import decode, encode
from escher.schemas.messages import MAX_PLAYBACK_FRAMES, Prototype
from escher.services.fel.core import FelController, FelParams, JointInput


def _proto(**fields) -> Prototype:
    return Prototype(t=0.0, frame=fields.pop("frame", 0), joint="pan", class_id=0, **fields)


@pytest.mark.parametrize("values, per_sample", [
    (MAX_PLAYBACK_FRAMES + 1, 1),  # too many values
    (10_000, 1),  # the old limit: over five minutes at 30 Hz
    (10, MAX_PLAYBACK_FRAMES // 10 + 1),  # few values, each held too long
    (10_000, 1000),  # the old worst case: 10 million frames, about four days
])
def test_a_prototype_that_plays_too_long_is_refused(values: int, per_sample: int) -> None:
    with pytest.raises(ValidationError, match="at most"):
        _proto(values=[0.1] * values, frames_per_sample=per_sample)


def test_a_prototype_that_plays_too_long_is_refused_on_the_wire() -> None:
    ok = _proto(values=[0.1] * 10, frames_per_sample=MAX_PLAYBACK_FRAMES // 10)
    assert decode(encode(ok), Prototype) == ok  # exactly the bound is fine
    raw = encode(ok).replace(b'"frames_per_sample":180', b'"frames_per_sample":181')
    assert raw != encode(ok)
    with pytest.raises(Exception, match="at most"):
        decode(raw, Prototype)


def test_a_controller_refuses_a_prototype_that_starts_too_far_ahead() -> None:
    c = FelController(FelParams(joint="pan"), mode="linear")
    c.step(JointInput(frame=100, t=100 / 30, seen=True, error=(10.0, 0.0)))
    with pytest.raises(ValueError, match="frames after"):
        c.play(_proto(frame=100 + MAX_PLAYBACK_FRAMES + 1, values=[0.5]))
    assert c.mode == "linear"
    c.play(_proto(frame=100 + MAX_PLAYBACK_FRAMES, values=[0.5]))
    assert c.mode == "linear"  # until its frame
    c.step(JointInput(frame=100 + MAX_PLAYBACK_FRAMES, t=0.0, seen=True, error=(10.0, 0.0)))
    assert c.mode == "playback"
