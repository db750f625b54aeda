"""Every message: round trip, header fields, strictness, finite floats, versions."""

from __future__ import annotations

import json
import math

import pytest

from escher.errors import DecodeError
from escher.schemas import codec, keys
from escher.schemas.export import export, json_schema
from escher.schemas.messages import (
    MESSAGES,
    Category,
    Clock,
    ConfigReply,
    ConfigRequest,
    EyeTruth,
    FelDiagnostics,
    Frame,
    GroundTruth,
    JointCommand,
    JointReading,
    JointState,
    MemoryAnswer,
    Progress,
    Prototype,
    TargetObservation,
)

JOINT_READINGS = {j: JointReading(q=0.1 * i, qdot=-0.2 * i) for i, j in
                  enumerate(("pan", "tilt", "vergence_left", "vergence_right"))}

SAMPLES = {
    Clock: Clock(t=1.0, frame=30, clock="lockstep", period=1 / 30, wall=1.7e9),
    JointState: JointState(t=0.5, frame=15, joints=JOINT_READINGS),
    Frame: Frame(t=0.0, frame=0, eye="left", width=4, height=3, step=4, data=bytes(range(12)),
                 joints={"pan": 0.1}),
    GroundTruth: GroundTruth(t=0.1, frame=3, present=True, position=(1.0, 0.0, 0.2), label="horizontal",
                             eyes={"left": EyeTruth(visible=True, horizontal=0.01, vertical=-0.02,
                                                    eccentricity=0.022, distance=1.5, pixel=(240.5, 239.0))}),
    TargetObservation: TargetObservation(t=0.1, frame=3, eye="right", seen=True, centroid=(250.0, 239.5),
                                         error=(10.5, 0.0), target_flow=(3.0, -1.0), features=120,
                                         inlier_ratio=0.9),
    JointCommand: JointCommand(t=0.1, frame=3, joint="tilt", kind="position", value=0.05,
                               u_fb=0.01, u_nn=0.04, mode="adaptive"),
    FelDiagnostics: FelDiagnostics(t=0.1, frame=3, joint="pan", mode="adaptive", u_fb=0.1, u_nn=0.3,
                                   dominance=0.75, weight_norm=2.0, learning_rate=0.01, learning=True),
    Category: Category(t=2.0, frame=60, gesture=4, winner=(3, 5), class_id=2, membership=0.8,
                       quantisation_error=0.4),
    Prototype: Prototype(t=2.0, frame=61, joint="vergence_left", class_id=2, values=[0.1, 0.2, 0.0]),
    MemoryAnswer: MemoryAnswer(t=2.0, frame=64, prototypes=4, closes_next=True),
    ConfigRequest: ConfigRequest(op="set", mode="linear", params={"gain": 2e-4, "name": "x", "on": True}),
    ConfigReply: ConfigReply(ok=True, service="fel-pan", mode="adaptive", params={"gain": 1e-4},
                             dropped={"escher/h/x": 2}),
    Progress: Progress(service="fel-pan", turns=120, handled=90, pending=2),
}


def test_every_message_has_a_sample():
    assert set(SAMPLES) == set(MESSAGES)


@pytest.mark.parametrize("cls", MESSAGES, ids=lambda c: c.SCHEMA)
def test_round_trip(cls):
    message = SAMPLES[cls]
    payload = codec.encode(message)
    back = codec.decode(payload, cls)
    assert back == message
    assert codec.decode_any(payload) == message
    if cls is Frame:
        assert back.data == message.data


@pytest.mark.parametrize("cls", MESSAGES, ids=lambda c: c.SCHEMA)
def test_payload_names_schema_and_version(cls):
    payload = codec.encode(SAMPLES[cls])
    assert codec.schema_of(payload) == cls.SCHEMA
    head = payload[8:8 + int.from_bytes(payload[4:8], "little")] if payload[:4] == codec.MAGIC else payload
    data = json.loads(head)
    assert data["schema"] == cls.SCHEMA and data["version"] == cls.VERSION


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_floats_rejected(bad):
    with pytest.raises(ValueError):
        JointCommand(t=0.0, frame=0, joint="pan", kind="position", value=bad)
    payload = json.dumps({"schema": "escher.JointCommand", "version": 1, "t": 0.0, "frame": 0,
                          "joint": "pan", "kind": "position", "value": "NaN" if math.isnan(bad) else str(bad)})
    with pytest.raises(DecodeError, match="valid number"):  # strict: a string is no number
        codec.decode(payload.encode(), JointCommand)
    raw = b'{"schema":"escher.Clock","version":1,"t":NaN,"frame":0,"clock":"lockstep","period":0.03,"wall":0}'
    with pytest.raises(DecodeError):
        codec.decode(raw, Clock)


@pytest.mark.parametrize("payload, reason", [
    (b'{"schema":"escher.JointCommand","version":1,"t":"soon","frame":0,"joint":"pan","kind":"position"}', "t"),
    (b'{"schema":"escher.JointCommand","version":1,"t":0,"frame":-1,"joint":"pan","kind":"position"}', "frame"),
    (b'{"schema":"escher.JointCommand","version":1,"t":0,"frame":0,"joint":"neck","kind":"position"}', "joint"),
    (b'{"schema":"escher.JointCommand","version":1,"t":0,"frame":0,"joint":"pan","kind":"position","x":1}', "x"),
    (b'{"schema":"escher.JointCommand","version":9,"t":0,"frame":0,"joint":"pan","kind":"position"}', "newer"),
    (b'{"schema":"escher.Clock","version":1,"t":0,"frame":0,"joint":"pan","kind":"position"}', "expected"),
    (b'[1, 2, 3]', "object"),
    (b'\xff\xfe garbage', "JSON"),
    (b'', "JSON"),
])
def test_wrong_payloads_rejected_with_reason(payload, reason):
    with pytest.raises(DecodeError, match=reason):
        codec.decode(payload, JointCommand)


def test_older_version_accepted():
    payload = b'{"schema":"escher.Clock","version":1,"t":0,"frame":0,"clock":"realtime","period":0.03,"wall":0}'
    assert codec.decode(payload, Clock).version == 1


def test_frame_size_mismatch_rejected():
    good = codec.encode(SAMPLES[Frame])
    with pytest.raises(DecodeError, match="bytes"):
        codec.decode(good[:-1], Frame)
    with pytest.raises(DecodeError, match="truncated|follow"):
        codec.decode(good[:10], Frame)
    with pytest.raises(DecodeError, match="binary envelope|plain JSON"):
        codec.decode(good, Clock)
    with pytest.raises(ValueError, match="step"):
        Frame(t=0, frame=0, eye="left", width=4, height=3, step=2)


def test_frame_pixels_are_raw_not_base64():
    frame = Frame(t=0, frame=0, eye="left", width=480, height=480, step=480, data=bytes(480 * 480))
    payload = codec.encode(frame)
    assert len(payload) < 480 * 480 + 512
    assert payload.endswith(bytes(480 * 480))


def test_joint_state_needs_all_joints():
    with pytest.raises(ValueError, match="lacks"):
        JointState(t=0, frame=0, joints={"pan": JointReading(q=0, qdot=0)})


def test_seen_target_needs_centroid():
    with pytest.raises(ValueError, match="centroid"):
        TargetObservation(t=0, frame=0, eye="left", seen=True)


def test_schemas_export(tmp_path):
    written = export(tmp_path)
    assert len(written) == len(MESSAGES)
    for cls in MESSAGES:
        schema = json.loads((tmp_path / f"{cls.SCHEMA}.v{cls.VERSION}.json").read_text())
        assert schema["type"] == "object"
        assert schema["properties"]["schema"]["const"] == cls.SCHEMA
        assert schema == json_schema(cls)
    assert "data" not in json_schema(Frame)["properties"]


def test_exported_schemas_validate_samples(tmp_path):
    jsonschema = pytest.importorskip("jsonschema")
    for cls, sample in SAMPLES.items():
        jsonschema.validate(json.loads(sample.to_json_bytes()), json_schema(cls))
        bad = json.loads(sample.to_json_bytes()) | {"unexpected": 1}
        with pytest.raises(jsonschema.ValidationError):
            jsonschema.validate(bad, json_schema(cls))


def test_key_layout():
    assert keys.schema_for("plant/camera/left") is Frame
    assert keys.schema_for("joint/pan/command") is JointCommand
    assert keys.schema_for(keys.target("right")) is TargetObservation
    assert keys.schema_for("nothing/here") is None
    with pytest.raises(ValueError):
        keys.head_prefix("a/b")
    with pytest.raises(ValueError):
        keys.head_prefix("*")


_COMMAND = {"schema": "escher.JointCommand", "version": 1, "t": 0.5, "frame": 3, "joint": "pan",
            "kind": "position", "value": 0.1}


@pytest.mark.parametrize("change, text", [
    ({"value": "1.5"}, None),            # a string is not a float
    ({"t": "0.5"}, None),
    ({"value": True}, None),             # nor is a boolean
    ({"frame": True}, None),
    ({"frame": 3.0}, None),              # a frame index is an integer
    ({"frame": 10**20}, None),           # 21 digits: past MAX_INT_DIGITS
    (None, '{"schema":"escher.JointCommand","version":1,"t":0.5,"frame":3,"joint":"pan",'
           '"kind":"position","value":0.1,"value":50.0}'),  # a key twice
    (None, '{"schema":"escher.JointCommand","version":1,"t":0.5,"frame":' + "9" * 4000 +
           ',"joint":"pan","kind":"position"}'),
    (None, '{"schema":"escher.JointCommand","version":1,"t":Infinity,"frame":3,"joint":"pan",'
           '"kind":"position"}'),
], ids=["string-float", "string-time", "bool-float", "bool-frame", "float-frame", "huge-frame",
        "duplicate-key", "4000-digit-frame", "infinity"])
def test_decoding_is_strict(change, text):
    payload = (text or json.dumps({**_COMMAND, **change})).encode()
    with pytest.raises(DecodeError):
        codec.decode(payload, JointCommand)


def test_strict_decoding_still_takes_integers_as_floats_and_lists_as_tuples():
    message = codec.decode(json.dumps({**_COMMAND, "t": 1, "value": 0}).encode(), JointCommand)
    assert message.t == 1.0 and isinstance(message.value, float)
    obs = codec.decode(b'{"schema":"escher.TargetObservation","version":1,"t":0,"frame":0,"eye":"left",'
                       b'"seen":true,"centroid":[10,20.5],"error":[-229.5,-219]}', TargetObservation)
    assert obs.centroid == (10.0, 20.5)


@pytest.mark.parametrize("field, value", [
    ("seen", 1), ("seen", "true"), ("features", True), ("features", 3.0), ("inlier_ratio", "0.5"),
    ("inlier_ratio", False),
])
def test_every_field_is_strict_not_only_the_bounded_numbers(field, value):
    data = {"schema": "escher.TargetObservation", "version": 1, "t": 0, "frame": 0, "eye": "left",
            "seen": False, field: value}
    with pytest.raises(DecodeError):
        codec.decode(json.dumps(data).encode(), TargetObservation)
