"""Properties of the layers under every service: the codec refuses every malformed payload
with a DecodeError and nothing else; a node drops and counts exactly what it must, per
key, never lets an exception into the transport's thread, and answers config queries
even when a getter fails; the recorder's and the view's cores survive valid but extreme
messages."""

from __future__ import annotations

import random
import threading

import numpy as np
import pytest
from bad_payloads import ANY_SCHEMA_MUTATIONS, EXAMPLES, MUTATIONS, bad_payload, clock, command, observation
from hypothesis import given, settings
from hypothesis import strategies as st
from pydantic import model_validator

from escher.bus import MemoryBus
from escher.errors import DecodeError
from escher.node import Node, query_config
from escher.schemas import codec, keys
from escher.schemas.base import Message
from escher.schemas.messages import (
    EYES,
    MAX_FLOW,
    MAX_PIXELS,
    MAX_TIME,
    Frame,
    JointCommand,
    TargetObservation,
)

PURE = settings(max_examples=150, deadline=None, derandomize=True, database=None)
SCHEMAS = sorted(EXAMPLES, key=lambda c: c.SCHEMA)


@PURE
@given(cls=st.sampled_from(SCHEMAS), data=st.data())
def test_the_codec_refuses_every_malformed_payload_with_a_decode_error(cls, data):
    payload = data.draw(bad_payload(EXAMPLES[cls]))
    with pytest.raises(DecodeError):
        codec.decode(payload, cls)


@PURE
@given(cls=st.sampled_from(SCHEMAS), data=st.data())
def test_decode_any_refuses_every_payload_that_no_schema_reads(cls, data):
    with pytest.raises(DecodeError):
        codec.decode_any(data.draw(bad_payload(EXAMPLES[cls], ANY_SCHEMA_MUTATIONS)))


@PURE
@given(payload=st.binary(max_size=300), cls=st.sampled_from(SCHEMAS))
def test_no_bytes_make_the_codec_raise_anything_but_a_decode_error(payload, cls):
    for attempt in (payload, codec.MAGIC + payload, payload + codec.encode(EXAMPLES[cls])):
        try:
            codec.decode(attempt, cls)
        except DecodeError:
            pass
        try:
            codec.decode_any(attempt)
        except DecodeError:
            pass


def test_each_mutation_is_refused_for_each_schema():
    """The deterministic batches of the process tests: every mutation of every schema."""
    for cls, example in EXAMPLES.items():
        for mutation in MUTATIONS:
            for seed in range(20):
                with pytest.raises(DecodeError):
                    codec.decode(mutation(example, random.Random(seed)), cls)


def test_json_the_parser_cannot_take_is_a_decode_error_with_a_reason():
    long_int = b'{"schema":"escher.Clock","version":1,"t":0,"frame":' + b"7" * 5000 + b"}"
    with pytest.raises(DecodeError, match="not JSON"):
        codec.decode(long_int, JointCommand)
    with pytest.raises(DecodeError, match="not JSON"):
        codec.decode(b"[" * 100_000, JointCommand)
    with pytest.raises(DecodeError, match="not JSON"):
        codec.schema_of(b'{"a":' * 100_000)


bounded = st.floats(-MAX_PIXELS, MAX_PIXELS, allow_nan=False)


@PURE
@given(error=st.tuples(bounded, bounded),
       flow=st.tuples(st.floats(-MAX_FLOW, MAX_FLOW), st.floats(-MAX_FLOW, MAX_FLOW)),
       t=st.floats(0, MAX_TIME), frame=st.integers(0, 2**62))
def test_extreme_values_within_the_bounds_round_trip_exactly(error, flow, t, frame):
    obs = TargetObservation(t=t, frame=frame, eye="left", seen=True, centroid=error, error=error, target_flow=flow)
    assert codec.decode(codec.encode(obs), TargetObservation) == obs


@PURE
@given(value=st.one_of(st.floats(allow_nan=True, allow_infinity=True).filter(lambda v: not abs(v) <= 1e6),
                       st.sampled_from([1e6 * (1 + 1e-15), -1e300, 1e308])))
def test_a_command_value_beyond_its_bound_is_refused_like_nan(value):
    with pytest.raises(ValueError):
        JointCommand(t=0.0, frame=0, joint="pan", kind="velocity", value=value)


@pytest.mark.parametrize("relative, message, refused", [
    ("plant/camera/left", EXAMPLES[Frame], False),
    ("plant/camera/right", EXAMPLES[Frame], True),
    ("vision/right/target", observation(eye="left"), True),
    ("vision/left/target", observation(eye="left"), False),
    ("joint/tilt/command", command(joint="pan"), True),
    ("joint/pan/command", command(joint="pan"), False),
    ("clock", clock(), False),
    ("some/other/key", command(joint="pan"), False),
])
def test_a_payload_must_name_the_eye_or_joint_of_its_key(relative, message, refused):
    reason = keys.disagreement(relative, message)
    assert (reason is not None) == refused
    if refused:
        assert relative in reason


# ------------------------------------------------------------------------------ the node


def node_with(handler, cls=JointCommand, latest_only=False):
    net = MemoryBus()
    node = Node("probe", "h", net.attach())
    node.subscribe("joint/*/command", cls, handler, latest_only=latest_only)
    return net.attach(), node


@PURE
@given(items=st.lists(st.tuples(st.sampled_from(["bad", "good", "refused", "mislabelled"]), st.data()), max_size=25),
       latest_only=st.booleans())
def test_a_node_counts_exactly_what_it_drops_and_hands_over_every_valid_message(items, latest_only):
    handled: list[int] = []

    def handler(cmd: JointCommand) -> None:
        if cmd.u_fb:  # the service refuses this one
            raise ValueError("refused")
        handled.append(cmd.frame)

    peer, node = node_with(handler, latest_only=latest_only)
    sent = {"bad": 0, "good": [], "refused": 0, "mislabelled": 0}
    for i, (kind, data) in enumerate(items):
        if kind == "bad":
            payload = data.draw(bad_payload(command()))
        elif kind == "mislabelled":
            payload = codec.encode(command(i, "tilt"))
        else:
            payload = codec.encode(JointCommand(t=0.0, frame=i, joint="pan", kind="hold",
                                                u_fb=1.0 if kind == "refused" else 0.0))
        peer.put("escher/h/joint/pan/command", payload)
        if kind == "good":
            sent["good"].append(i)
        else:
            sent[kind] += 1
        if latest_only:  # a latest-only slot keeps the newest: hand each over before the next
            while node.spin_once(0):
                pass
    while node.spin_once(0):
        pass
    key = "escher/h/joint/pan/command"
    assert node.stats.dropped[key] == sent["bad"] + sent["refused"] + sent["mislabelled"]
    assert node.stats.received[key] == len(sent["good"]) + sent["refused"]
    assert handled == sent["good"]


class Fragile(Message):
    """A schema whose validator fails with something pydantic does not turn into a ValidationError."""

    SCHEMA = "test.Fragile"
    VERSION = 1
    n: int = 0

    @model_validator(mode="after")
    def _explode(self) -> "Fragile":
        if self.n == 13:
            raise KeyError("unlucky")
        return self


def test_an_unexpected_decoding_error_costs_one_payload_not_the_transport_thread():
    handled: list[int] = []
    peer, node = node_with(lambda m: handled.append(m.n), cls=Fragile)
    for n in (1, 13, 2):
        payload = b'{"schema":"test.Fragile","version":1,"n":%d}' % n  # 13 would raise into put()
        peer.put("escher/h/joint/pan/command", payload)
    while node.spin_once(0):
        pass
    assert handled == [1, 2]
    assert node.stats.dropped["escher/h/joint/pan/command"] == 1


def test_a_config_getter_that_fails_is_answered_with_the_reason_and_the_node_goes_on():
    net = MemoryBus()
    node = Node("probe", "h", net.attach())
    calls = [0]

    def get():
        calls[0] += 1
        if calls[0] == 1:
            return None, {"weight_norm": float("inf")}  # not a valid reply (not finite)
        if calls[0] == 2:
            raise OverflowError("Numerical result out of range")
        return "ok", {"n": 1}

    node.serve_config(get, lambda m, p: None)
    node.ready()
    thread = threading.Thread(target=node.spin, daemon=True)
    thread.start()
    peer = net.attach()
    try:
        first, second = query_config(peer, "h", "probe", timeout=30), query_config(peer, "h", "probe", timeout=30)
        third = query_config(peer, "h", "probe", timeout=30)
    finally:
        node.request_stop()
        thread.join(30)
    assert not first.ok and "finite" in first.error
    assert not second.ok and "out of range" in second.error
    assert third.ok and third.params == {"n": 1}


# ------------------------------------------------------------------------------ recorder and view cores


def test_a_message_stamped_before_the_recording_epoch_is_dropped_and_counted(tmp_path):
    """log time = epoch + t must fit MCAP's unsigned 64-bit ns; the first message fixes the
    epoch at wall - t, so a later message with a much smaller t (not the plant's clock,
    which would start a new file) would land before 1970."""
    from escher.services.recorder.core import Recorder, RecorderSettings

    recorder = Recorder(RecorderSettings(output=tmp_path / "e.mcap"))
    assert recorder.add("escher/h/clock", codec.encode(clock().model_copy(update={"t": MAX_TIME})))
    assert not recorder.add("escher/h/joint/pan/command", codec.encode(command().model_copy(update={"t": 0.0})))
    assert recorder.dropped == {"escher/h/joint/pan/command": 1} and "time range" in recorder.last_drop
    assert recorder.add("escher/h/joint/pan/command", codec.encode(command().model_copy(update={"t": MAX_TIME})))
    far = Recorder(RecorderSettings(output=tmp_path / "f.mcap", epoch_ns=2**64 - 10**18))
    assert not far.add("escher/h/clock", codec.encode(clock().model_copy(update={"t": MAX_TIME})))
    assert far.add("escher/h/clock", codec.encode(clock().model_copy(update={"t": 1.0})))
    assert recorder.close() and far.close()


frames = st.builds(
    lambda w, h, enc, pad, eye, seed: Frame(
        t=0.1, frame=1, eye=eye, width=w, height=h, encoding=enc, step=w * (1 if enc == "mono8" else 3) + pad,
        data=np.random.default_rng(seed).integers(0, 256, h * (w * (1 if enc == "mono8" else 3) + pad),
                                                  dtype=np.uint8).tobytes()),
    st.integers(1, 64), st.integers(1, 64), st.sampled_from(["mono8", "rgb8", "bgr8"]), st.integers(0, 3),
    st.sampled_from(EYES), st.integers(0, 1000))
pixels = st.floats(-MAX_PIXELS, MAX_PIXELS, allow_nan=False)


@settings(max_examples=60, deadline=None, derandomize=True, database=None)
@given(frame=frames, centroid=st.none() | st.tuples(pixels, pixels), error=st.tuples(pixels, pixels))
def test_the_view_draws_any_valid_frame_with_any_valid_observation(frame, centroid, error):
    from escher.services.view.core import ViewCore

    core = ViewCore(window=10.0)
    core.on_frame(frame)
    core.on_target(TargetObservation(t=0.1, frame=1, eye=frame.eye, seen=centroid is not None, centroid=centroid,
                                     error=error))
    panel = core.panel(frame.eye)
    assert panel is not None and panel.dtype == np.uint8 and panel.ndim == 3
