"""Malformed payloads for every schema a service subscribes to.

Each *mutation* turns a valid message into bytes that decoding must refuse, by
construction (the comment on each says why), so a test can count exactly how many
payloads a service has to drop. The same mutations serve two masters:

* :func:`bad_payload` is a hypothesis strategy (one mutation, its randomness drawn by
  hypothesis, so examples shrink and a seed replays them);
* :func:`seeded_batch` is a fixed list for the process tests, every mutation in turn,
  from a ``random.Random(seed)``.
"""

from __future__ import annotations

import json
import random
import struct
from collections.abc import Callable
from typing import Any

from hypothesis import strategies as st

from escher.schemas import codec
from escher.schemas.base import Message
from escher.schemas.messages import (
    BY_SCHEMA,
    Category,
    Clock,
    EyeTruth,
    FelDiagnostics,
    Frame,
    GroundTruth,
    JointCommand,
    JointReading,
    JointState,
    Prototype,
    TargetObservation,
)

Path = tuple[Any, ...]
_HOLE = "\u0000hole\u0000"  # a placeholder replaced by raw JSON text (NaN, a 5000-digit integer …)
_HOLE_JSON = json.dumps(_HOLE)


def joint_state(frame: int = 3, q: float = 0.1) -> JointState:
    return JointState(t=frame / 30, frame=frame, joints={
        j: JointReading(q=q, qdot=-0.2) for j in ("pan", "tilt", "vergence_left", "vergence_right")})


def observation(frame: int = 3, eye: str = "left", ex: float = 12.0) -> TargetObservation:
    return TargetObservation(t=frame / 30, frame=frame, eye=eye, seen=True, centroid=(239.5 + ex, 230.0),
                             error=(ex, -9.5), target_flow=(40.0, -3.0), ego_flow=(1.5, 2.5), features=30,
                             inlier_ratio=0.75, error_deg=(1.2, -0.9))


def command(frame: int = 3, joint: str = "pan", value: float = 0.05, kind: str = "position") -> JointCommand:
    return JointCommand(t=frame / 30, frame=frame, joint=joint, kind=kind, value=value, u_fb=0.01,
                        u_nn=0.04, mode="adaptive")


def small_frame(frame: int = 3, eye: str = "left", width: int = 8, height: int = 4) -> Frame:
    data = bytes((i * 37) % 256 for i in range(width * height))
    return Frame(t=frame / 30, frame=frame, eye=eye, width=width, height=height, step=width,
                 joints={"pan": 0.1, "tilt": -0.1, "vergence_left": 0.0, "vergence_right": 0.0}, data=data)


def prototype(frame: int = 40, joint: str = "pan") -> Prototype:
    return Prototype(t=1.0, frame=frame, joint=joint, class_id=2, kind="velocity", values=[0.1, 0.2, -0.1])


def truth(frame: int = 3) -> GroundTruth:
    eye = EyeTruth(visible=True, horizontal=0.01, vertical=-0.02, eccentricity=0.03, distance=2.0,
                   pixel=(250.0, 230.0))
    return GroundTruth(t=frame / 30, frame=frame, present=True, position=(2.0, 0.1, 0.2), label="light",
                       eyes={"left": eye, "right": eye},
                       joints={"pan": 0.0, "tilt": 0.0, "vergence_left": 0.01, "vergence_right": -0.01})


def clock(frame: int = 3) -> Clock:
    return Clock(t=frame / 30, frame=frame, clock="lockstep", period=1 / 30, wall=1.7e9)


def diagnostics(frame: int = 3, joint: str = "pan") -> FelDiagnostics:
    return FelDiagnostics(t=frame / 30, frame=frame, joint=joint, mode="adaptive", signal=12.0, u_fb=0.01,
                          u_nn=0.02, dominance=0.3, weight_norm=3.5, learning_rate=0.02, learning=True)


def category(frame: int = 3) -> Category:
    return Category(t=frame / 30, frame=frame, gesture=1, winner=(2, 3), class_id=0, membership=0.9,
                    quantisation_error=0.2)


EXAMPLES: dict[type[Message], Message] = {
    m.__class__: m for m in (joint_state(), observation(), command(), small_frame(), prototype(), truth(),
                             clock(), diagnostics(), category())
}


# ---------------------------------------------------------------------- JSON trees


def _split(example: Message) -> tuple[dict, bytes | None]:
    """The example's JSON object and (for a Frame) its pixels."""
    wire = codec.encode(example)
    if isinstance(example, Frame):
        (n,) = struct.unpack_from("<I", wire, 4)
        return json.loads(wire[8:8 + n]), wire[8 + n:]
    return json.loads(wire), None


def _join(tree: dict, blob: bytes | None, raw: str | None = None) -> bytes:
    """Bytes on the wire for a JSON tree (``raw`` fills the placeholder hole, if any)."""
    text = json.dumps(tree, allow_nan=True)
    if raw is not None:
        assert text.count(_HOLE_JSON) == 1
        text = text.replace(_HOLE_JSON, raw)
    head = text.encode()
    if blob is None:
        return head
    return codec.MAGIC + struct.pack("<I", len(head)) + head + blob


def _leaves(node: Any, path: Path = ()) -> list[tuple[Path, Any]]:
    """Every (path, value) of a JSON tree: leaves and containers, the root excluded."""
    out: list[tuple[Path, Any]] = []
    items = node.items() if isinstance(node, dict) else enumerate(node) if isinstance(node, list) else ()
    for k, v in items:
        if path == () and k in ("schema", "version"):
            continue  # the header has its own mutation
        out.append(((*path, k), v))
        out.extend(_leaves(v, (*path, k)))
    return out


def _set(tree: dict, path: Path, value: Any) -> dict:
    tree = json.loads(json.dumps(tree))
    node = tree
    for k in path[:-1]:
        node = node[k]
    node[path[-1]] = value
    return tree


def _floats(tree: dict) -> list[Path]:
    return [p for p, v in _leaves(tree) if isinstance(v, float)]


# ---------------------------------------------------------------------- mutations
# Each takes the valid example and a random.Random and returns bytes decode must refuse.


def random_bytes(example: Message, rng: random.Random) -> bytes:
    """Noise: no schema, no JSON object."""
    return b"" if rng.random() < 0.1 else rng.randbytes(rng.randint(1, 80))


def truncated(example: Message, rng: random.Random) -> bytes:
    """A proper prefix: an unclosed JSON object, a cut envelope header, or fewer pixels than the
    header declares (the one cut that leaves a complete header and no pixels is skipped: a
    Frame without data is a valid header-only message)."""
    wire = codec.encode(example)
    cut = rng.randrange(len(wire))
    if isinstance(example, Frame):
        (n,) = struct.unpack_from("<I", wire, 4)
        if cut == 8 + n:
            cut -= 1
    return wire[:cut]


def not_an_object(example: Message, rng: random.Random) -> bytes:
    """JSON, but not an object."""
    head = rng.choice([b"[]", b"null", b"42", b'"escher"', b"true", b"[1, 2, 3]", b"-0.5"])
    if isinstance(example, Frame):
        return codec.MAGIC + struct.pack("<I", len(head)) + head + example.data
    return head


_WRONG = {  # JSON values the (lax) validation still refuses: no booleans or numeric text for numbers
    float: ["fast", [], {}, [1.0, 2.0], "NaN?"],
    int: ["seven", 1.5, [], {}, "1e3"],
    bool: ["maybe", [], {}, 2.5, "2"],
    str: [7, [], {}, 2.5, False],
    list: ["fast", 3.0, {}, True],
    dict: ["fast", 3.0, [1, 2], True],
}


def wrong_type(example: Message, rng: random.Random) -> bytes:
    """One field (nested ones too) of the wrong JSON type: text for a number, a list for a
    name, a number for a dict… (never None, which optional fields take, nor a boolean or
    numeric text for a number, which pydantic's lax mode reads as one)."""
    tree, blob = _split(example)
    candidates = [(p, v) for p, v in _leaves(tree) if v is not None and type(v) in _WRONG]
    path, value = rng.choice(candidates)
    wrong = rng.choice(_WRONG[type(value)])
    return _join(_set(tree, path, wrong), blob)


def non_finite(example: Message, rng: random.Random) -> bytes:
    """NaN, ±Infinity or a literal that overflows to infinity (1e999) in a float field, as
    raw JSON text (Python's json reads all of them)."""
    tree, blob = _split(example)
    path = rng.choice(_floats(tree))
    token = rng.choice(["NaN", "Infinity", "-Infinity", "1e999", "-1e999", "1e400"])
    return _join(_set(tree, path, _HOLE), blob, token)


def huge(example: Message, rng: random.Random) -> bytes:
    """A finite float far beyond every field's bound (schemas/messages.py, ``MAX_*``)."""
    tree, blob = _split(example)
    path = rng.choice(_floats(tree))
    value = rng.choice([1e300, -1e300, 1.7976931348623157e308, -1.7976931348623157e308, 1e20, -1e20, 5e13])
    return _join(_set(tree, path, value), blob)


def long_integer(example: Message, rng: random.Random) -> bytes:
    """An integer with more digits than Python converts (4300): json raises ValueError."""
    tree, blob = _split(example)
    return _join(_set(tree, ("frame",), _HOLE), blob, "9" * rng.randint(4301, 6000))


def deep_nesting(example: Message, rng: random.Random) -> bytes:
    """Nesting deeper than the JSON parser recurses (RecursionError)."""
    n = rng.randint(5000, 50000)
    head = rng.choice([b"[" * n, b'{"a":' * n, b'{"t":' + b"[" * n])
    if isinstance(example, Frame):
        return codec.MAGIC + struct.pack("<I", len(head)) + head
    return head


def bad_header(example: Message, rng: random.Random) -> bytes:
    """An unknown, newer or malformed schema name or version."""
    tree, blob = _split(example)
    if rng.random() < 0.5:
        value = rng.choice([example.VERSION + 1, example.VERSION + 1000, 0, -1, "1", 1.5, None, True, 10**30])
        tree["version"] = value
    else:
        others = sorted(n for n in BY_SCHEMA if n != example.SCHEMA)
        tree["schema"] = rng.choice(["escher.Nope", "", example.SCHEMA.lower(), 5, None, rng.choice(others)])
    return _join(tree, blob)


def extra_field(example: Message, rng: random.Random) -> bytes:
    """A field the schema does not have (messages forbid extras, sub-records too)."""
    tree, blob = _split(example)
    containers = [()] + [p for p, v in _leaves(tree) if isinstance(v, dict)]
    path = rng.choice(containers)
    name = rng.choice(["surprise", "t_", "__proto__", "Schema"])
    if path == ():
        tree[name] = rng.choice([1, "x", None, [0.5]])
    else:
        tree = _set(tree, (*path, name), 1)
    return _join(tree, blob)


def missing_field(example: Message, rng: random.Random) -> bytes:
    """A required field left out."""
    tree, blob = _split(example)
    required = [f.alias or name for name, f in type(example).model_fields.items() if f.is_required()]
    del tree[rng.choice(required)]
    return _join(tree, blob)


def out_of_range(example: Message, rng: random.Random) -> bytes:
    """A number outside its field's range: a negative time or frame index."""
    tree, blob = _split(example)
    field = rng.choice(["t", "frame"])
    tree[field] = rng.choice([-1, -1e-9, -(10**6)]) if field == "t" else rng.choice([-1, -(10**12)])
    return _join(tree, blob)


def not_utf8(example: Message, rng: random.Random) -> bytes:
    """Bytes that are not UTF-8 in the JSON text (or, in an envelope, a header length
    that no longer matches)."""
    wire = bytearray(codec.encode(example))
    if isinstance(example, Frame):
        (n,) = struct.unpack_from("<I", wire, 4)
        at = rng.randrange(9, 8 + n - 1)  # inside the header's JSON text
        wire[at] = rng.choice([0xFF, 0xC0, 0x80])
        return bytes(wire)
    at = rng.randrange(1, len(wire) - 1)
    return bytes(wire[:at]) + rng.choice([b"\xff", b"\xc3\x28", b"\xed\xa0\x80"]) + bytes(wire[at:])


def another_message(example: Message, rng: random.Random) -> bytes:
    """A valid message of another schema (a Clock on a command key)."""
    others = [m for cls, m in EXAMPLES.items() if cls is not type(example)]
    return codec.encode(rng.choice(others))


def wrong_wire(example: Message, rng: random.Random) -> bytes:
    """The wrong wire form: a Frame as plain JSON, anything else inside a binary envelope."""
    wire = codec.encode(example)
    if isinstance(example, Frame):
        (n,) = struct.unpack_from("<I", wire, 4)
        return wire[8:8 + n]
    return codec.MAGIC + struct.pack("<I", len(wire)) + wire + rng.randbytes(rng.randint(0, 8))


def frame_sizes(example: Message, rng: random.Random) -> bytes:
    """Only for a Frame: a header whose width × height × step disagrees with the pixels, a
    step shorter than a row, sizes out of range, or an envelope length that lies."""
    if not isinstance(example, Frame):
        return wrong_wire(example, rng)
    tree, blob = _split(example)
    choice = rng.randrange(6)
    if choice == 0:
        tree["height"] = tree["height"] + rng.randint(1, 100)
    elif choice == 1:
        tree["step"] = tree["step"] + rng.randint(1, 100)
    elif choice == 2:
        tree["width"] = tree["step"] + rng.randint(1, 100)  # step < width
    elif choice == 3:
        tree[rng.choice(["width", "height"])] = rng.choice([0, -4, 8193, 10**9])
    elif choice == 4:
        tree["encoding"] = rng.choice(["rgb8", "bgr8"])  # three bytes a pixel: step < width * 3
    else:
        head = json.dumps(tree).encode()
        return codec.MAGIC + struct.pack("<I", len(head) + rng.randint(1, 2**31)) + head + blob
    return _join(tree, blob)


MUTATIONS: tuple[Callable[[Message, random.Random], bytes], ...] = (
    random_bytes, truncated, not_an_object, wrong_type, non_finite, huge, long_integer, deep_nesting,
    bad_header, extra_field, missing_field, out_of_range, not_utf8, another_message, wrong_wire, frame_sizes,
)


#: For a reader of any schema (the recorder): a valid message of another schema is no fault.
ANY_SCHEMA_MUTATIONS = tuple(m for m in MUTATIONS if m is not another_message)


def bad_payload(example: Message, mutations: tuple = MUTATIONS) -> st.SearchStrategy[bytes]:
    """One malformed payload for ``example``'s schema (hypothesis draws the mutation and its randomness)."""
    return st.one_of(
        st.binary(max_size=120),
        st.tuples(st.sampled_from(mutations), st.randoms(use_true_random=False)).map(
            lambda pair: pair[0](example, pair[1])),
    )


def seeded_batch(example: Message, n: int, seed: int, mutations: tuple = MUTATIONS) -> list[bytes]:
    """``n`` malformed payloads, every mutation in turn, the same for the same seed."""
    rng = random.Random(seed)
    return [mutations[i % len(mutations)](example, random.Random(rng.getrandbits(64))) for i in range(n)]
