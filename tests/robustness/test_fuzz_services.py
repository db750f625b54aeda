"""Every subscribed key of every service, fuzzed in-process: each service's real ``run()``
on the in-memory bus gets hypothesis-drawn malformed payloads (bad_payloads.py) mixed
with valid ones, some of them extreme. For each example it must keep running, count in
its config reply (or node stats) exactly the payloads it had to drop, per key, and still
answer every valid message it was given, as if the bad ones had never come."""

from __future__ import annotations

import argparse
import itertools
import math
import queue
import random
import traceback

import numpy as np
import pytest
from bad_payloads import (
    ANY_SCHEMA_MUTATIONS,
    EXAMPLES,
    bad_payload,
    clock,
    command,
    joint_state,
    observation,
    prototype,
    small_frame,
    truth,
)
from fuzz_harness import Running, fuzz, interleave
from hypothesis import given
from hypothesis import strategies as st

from escher.schemas import codec, keys
from escher.schemas.messages import (
    EYES,
    JOINTS,
    MAX_ANGLE,
    MAX_COMMAND,
    MAX_FLOW,
    MAX_PIXELS,
    Category,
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

pytestmark = pytest.mark.timeout(300)

HEAD = "fuzz"

# A random.Random drawn whole, up front: hypothesis's own st.randoms() draws lazily, and a
# draw that overruns the example's data in the middle of a service interaction aborts the
# example there (a frame left unanswered stalls every later example of a stateful service).
SEEDED = st.integers(0, 2**32 - 1).map(random.Random)


def counts(reply, key: str) -> tuple[int, int]:
    return reply.dropped.get(key, 0), reply.received.get(key, 0)


def extreme(bound: float) -> st.SearchStrategy[float]:
    """Finite floats within ±bound, the bounds and tiny values over-represented."""
    return st.one_of(
        st.sampled_from([bound, -bound, 0.0, -0.0, 5e-324, bound / 3]),
        st.floats(-bound, bound, allow_nan=False, allow_infinity=False),
    )


def parse(module, *argv: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    module.add_arguments(parser)
    return parser.parse_args(list(argv))


# ------------------------------------------------------------------------------ vision


@pytest.fixture(scope="module")
def scene_images() -> dict[str, list[np.ndarray]]:
    """Two rendered 480x480 views per eye with a light in them (the plant's renderer)."""
    from escher.services.vision.scenes import Scene, light, rest_joints

    scene = Scene()
    out = {}
    for eye in EYES:
        point = scene.point_at(eye, rest_joints(), 1.0, 0.0, distance=20.0)
        out[eye] = [scene.image(eye, rest_joints(pan=0.5 * k), [light(point)])[0] for k in range(2)]
    return out


def frame_of(image: np.ndarray, eye: str, k: int, t: float, encoding: str = "mono8", pad: int = 0) -> Frame:
    h, w = image.shape[:2]
    if encoding != "mono8":
        image = np.repeat(image[:, :, None], 3, axis=2)
    rows = image.reshape(h, -1)
    if pad:
        rows = np.hstack([rows, np.full((h, pad), 7, np.uint8)])
    return Frame(t=t, frame=k, eye=eye, width=w, height=h, encoding=encoding, step=rows.shape[1],
                 data=np.ascontiguousarray(rows).tobytes())


GOOD_FRAMES = ("scene", "scene", "black", "white", "noise", "rgb8", "bgr8_padded")
REFUSED_FRAMES = ("small", "empty", "other_eye", "huge_header")


def test_vision_drops_every_bad_frame_and_answers_every_good_one(scene_images):
    from escher.services.vision import service as vision_service

    svc = Running("vision", HEAD, lambda node: vision_service.run(node, parse(vision_service)))
    answers: list[TargetObservation] = []
    svc.subscribe("vision/*/target", lambda _k, p: answers.append(codec.decode(p, TargetObservation)))
    frames = itertools.count()
    clock = {eye: 0.0 for eye in EYES}

    def good(kind: str, eye: str, rng: random.Random) -> Frame:
        k = next(frames)
        clock[eye] += rng.choice([1 / 30, 1 / 30, 1e-6, 0.3, 1.0])  # incl. a near-zero and a long gap
        t = clock[eye]
        if kind == "scene":
            return frame_of(scene_images[eye][k % 2], eye, k, t)
        if kind in ("black", "white"):
            return frame_of(np.full((480, 480), 0 if kind == "black" else 255, np.uint8), eye, k, t)
        noise = np.random.default_rng(k).integers(0, 256, (480, 480), dtype=np.uint8)
        if kind == "noise":
            return frame_of(noise, eye, k, t)
        return frame_of(scene_images[eye][k % 2], eye, k, t, kind[:4], pad=5 if "padded" in kind else 0)

    def refused(kind: str, eye: str) -> bytes:
        k = next(frames)
        if kind == "small":  # valid, but not the lens's size: the core refuses it
            return codec.encode(small_frame(k, eye))
        if kind == "empty":  # a header without pixels
            return codec.encode(Frame(t=1.0, frame=k, eye=eye, width=480, height=480, step=480))
        if kind == "huge_header":  # the largest frame the schema allows, one row of it
            return codec.encode(Frame(t=1.0, frame=k, eye=eye, width=8192, height=1, step=8192, data=bytes(8192)))
        other = "right" if eye == "left" else "left"  # valid, but for the other eye: the node refuses it
        return codec.encode(frame_of(scene_images[other][0], other, k, 1.0))

    @fuzz(25)
    @given(eye=st.sampled_from(EYES), bad=st.lists(bad_payload(small_frame()), max_size=6),
           refuse=st.lists(st.sampled_from(REFUSED_FRAMES), max_size=2),
           kinds=st.lists(st.sampled_from(GOOD_FRAMES), min_size=1, max_size=2), rng=SEEDED)
    def example(eye, bad, refuse, kinds, rng):
        runs.append(1)
        key = svc.key(keys.camera(eye))
        dropped, received = counts(svc.config(), key)
        goods = [good(kind, eye, rng) for kind in kinds]
        n = len(answers)
        for payload in interleave(rng, bad + [refused(kind, eye) for kind in refuse], [codec.encode(f) for f in goods]):
            svc.put(keys.camera(eye), payload)
        reply = svc.config()
        node_refused = refuse.count("other_eye")
        assert counts(reply, key) == (dropped + len(bad) + len(refuse),
                                      received + len(goods) + len(refuse) - node_refused)
        assert [(o.eye, o.frame) for o in answers[n:]] == [(eye, f.frame) for f in goods]

    runs: list[int] = []
    example()
    assert len(runs) >= 20, f"only {len(runs)} examples ran"
    assert svc.stop() == 0


# ------------------------------------------------------------------------------ plant


def in_limits(state: JointState, limits) -> list[str]:
    return [f"frame {state.frame} {j}: q = {r.q!r} outside [{limits[j].lower!r}, {limits[j].upper!r}]"
            for j, r in state.joints.items() if not limits[j].lower <= r.q <= limits[j].upper]


def test_plant_in_lockstep_refuses_bad_commands_and_no_command_moves_a_joint_out_of_its_limits():
    """Four fake controllers (participant tokens) answer every frame with an extreme but
    valid command per joint, among malformed, stale and mislabelled ones."""
    from escher.services.optics.kinematics import HeadConfig
    from escher.services.plant import service as plant_service

    limits = HeadConfig().limits
    states: queue.Queue[JointState] = queue.Queue()
    outside: list[str] = []
    seen: list[int] = []

    def on_state(_key: str, payload: bytes) -> None:
        state = codec.decode(payload, JointState)
        outside.extend(in_limits(state, limits))
        seen.append(state.frame)
        states.put(state)

    args = parse(plant_service, "--participants", "4", "--answer-timeout", "300", "--stimulus", "fixed_light")
    svc = Running("plant", HEAD, lambda node: plant_service.run(node, args))
    svc.subscribe(keys.JOINTS, on_state)
    for j in JOINTS:
        svc.peer.token(svc.key(f"lockstep/{j}/fuzz-{j}"))
    sent = {"valid": 0, "stale": 0}

    @fuzz(30)
    @given(kinds=st.lists(st.sampled_from(["position", "velocity", "hold"]), min_size=4, max_size=4),
           values=st.lists(extreme(MAX_COMMAND), min_size=4, max_size=4),
           bad=st.lists(st.tuples(st.sampled_from(JOINTS), bad_payload(command())), max_size=8),
           refuse=st.lists(st.tuples(st.sampled_from(JOINTS), st.sampled_from(["future", "past", "other_joint"])),
                           max_size=3),
           rng=SEEDED)
    def example(kinds, values, bad, refuse, rng):
        runs.append(1)
        try:
            check(kinds, values, bad, refuse, rng)
        except BaseException:
            # The plant keeps its state across examples: an example that fails before it
            # answers its frame stalls every later one (hypothesis replays the failing
            # example last), so the first failure is printed here, where it happened.
            print(f"example {len(runs)} failed:\n{traceback.format_exc()}")
            raise

    def check(kinds, values, bad, refuse, rng):
        state = states.get(timeout=120)
        k = state.frame
        before = svc.config()
        per_key = {j: [p for jj, p in bad if jj == j] for j in JOINTS}
        stale = 0
        for j, why in refuse:
            if why == "other_joint":  # a valid command for another joint, on this joint's key
                other = JOINTS[(JOINTS.index(j) + 1) % 4]
                per_key[j].append(codec.encode(command(k, other, 0.1)))
            elif why == "past" and k < 2:
                continue
            else:  # frame k - 2 was closed when frame k was captured; k + 10^6 never opened
                per_key[j].append(codec.encode(command(k - 2 if why == "past" else k + 10**6, j, 0.1)))
                stale += 1
        for i, j in enumerate(JOINTS):
            answer = JointCommand(t=state.t, frame=k, joint=j, kind=kinds[i], value=values[i], mode="adaptive")
            for payload in interleave(rng, per_key[j], [codec.encode(answer)]):
                svc.put(keys.command(j), payload)
        sent["valid"] += 4
        sent["stale"] += stale
        reply = svc.config()
        for j in JOINTS:
            key = svc.key(keys.command(j))
            assert reply.dropped.get(key, 0) - before.dropped.get(key, 0) == len(per_key[j])
        assert reply.params["stale"] - before.params["stale"] == stale
        assert not outside, outside[:5]

    runs: list[int] = []
    example()
    assert len(runs) >= 20, f"only {len(runs)} examples ran"
    reply = svc.config()
    assert svc.stop() == 0
    assert not outside, outside[:5]
    assert seen == list(range(len(seen))) and len(seen) >= 30
    assert reply.params["misses"] == 0 and reply.params["refused"] == 0
    assert reply.params["stale"] == sent["stale"]
    # every valid command is applied at its frame's time + 50 ms: all but the last two frames'
    assert reply.params["applied"] >= sent["valid"] - 8


# ------------------------------------------------------------------------------ fel


def fel_inputs(k: int) -> st.SearchStrategy:
    reading = st.builds(JointReading, q=extreme(MAX_ANGLE), qdot=extreme(MAX_ANGLE))
    state = st.builds(lambda r, o: JointState(t=k / 30, frame=k, joints={j: (r if j == "pan" else o) for j in JOINTS}),
                      reading, reading)

    def obs(eye: str):
        return st.builds(
            lambda seen, c, e, f: TargetObservation(t=k / 30, frame=k, eye=eye, seen=seen, centroid=c if seen else None,
                                                    error=e, target_flow=f),
            st.booleans(), st.tuples(extreme(MAX_PIXELS), extreme(MAX_PIXELS)),
            st.tuples(extreme(MAX_PIXELS), extreme(MAX_PIXELS)), st.tuples(extreme(MAX_FLOW), extreme(MAX_FLOW)))

    return st.tuples(state, obs("left"), obs("right"))


def test_fel_drops_bad_inputs_and_answers_every_frame_with_a_valid_command(tmp_path):
    from escher.services.fel import service as fel_service

    args = parse(fel_service, "--joint", "pan", "--checkpoint", "none", "--checkpoint-every", "3600")
    svc = Running("fel-pan", HEAD, lambda node: fel_service.run(node, args))
    commands: list[JointCommand] = []
    diagnostics: list[FelDiagnostics] = []
    svc.subscribe(keys.command("pan"), lambda _k, p: commands.append(codec.decode(p, JointCommand)))
    svc.subscribe(keys.diagnostics("pan"), lambda _k, p: diagnostics.append(codec.decode(p, FelDiagnostics)))
    frames = itertools.count()
    inputs = {keys.JOINTS: joint_state(), keys.target("left"): observation(eye="left"),
              keys.target("right"): observation(eye="right"), keys.prototype("pan"): prototype()}

    @fuzz(40)
    @given(data=st.data(), bad=st.lists(st.tuples(st.sampled_from(sorted(inputs)), st.data()), max_size=8),
           mislabelled=st.lists(st.sampled_from([keys.target("left"), keys.prototype("pan")]), max_size=2),
           play=st.none() | st.lists(extreme(MAX_ANGLE), min_size=1, max_size=5),
           rng=SEEDED)
    def example(data, bad, mislabelled, play, rng):
        runs.append(1)
        k = next(frames)
        state, left, right = data.draw(fel_inputs(k))
        before = svc.config()
        payloads = {key: [d.draw(bad_payload(inputs[key])) for kk, d in bad if kk == key] for key in inputs}
        for key in mislabelled:  # valid, but another eye's or joint's: the node refuses it
            wrong = observation(k, "right") if key.startswith("vision") else prototype(k, "tilt")
            payloads[key].append(codec.encode(wrong))
        goods = {keys.JOINTS: [state], keys.target("left"): [left], keys.target("right"): [right],
                 keys.prototype("pan"): [] if play is None else [
                     Prototype(t=k / 30, frame=k, joint="pan", class_id=1, kind=rng.choice(["position", "velocity"]),
                               values=play)]}
        n = len(commands)
        order = list(inputs)
        rng.shuffle(order)
        order.remove(keys.prototype("pan"))
        order.insert(0, keys.prototype("pan"))  # a prototype plays from its frame: send it first
        for key in order:
            for payload in interleave(rng, payloads[key], [codec.encode(m) for m in goods[key]]):
                svc.put(key, payload)
        reply = svc.config()
        for key in inputs:
            assert reply.dropped.get(svc.key(key), 0) - before.dropped.get(svc.key(key), 0) == len(payloads[key]), key
        assert [c.frame for c in commands[n:]] == [k], reply.error
        assert diagnostics[-1].frame == k
        assert reply.ok and math.isfinite(reply.params["weight_norm"]), reply.error

    runs: list[int] = []
    example()
    assert len(runs) >= 20, f"only {len(runs)} examples ran"
    assert svc.stop() == 0


# ------------------------------------------------------------------------------ memory


def test_memory_drops_bad_inputs_and_categorises_every_gesture_of_extreme_but_valid_frames(tmp_path):
    from escher.services.memory import service as memory_service

    args = parse(memory_service, "--state", "none")
    svc = Running("memory", HEAD, lambda node: memory_service.run(node, args))
    categories: list[Category] = []
    svc.subscribe(keys.CATEGORY, lambda _k, p: categories.append(codec.decode(p, Category)))
    inputs = {**{keys.target(e): observation(eye=e) for e in EYES},
              **{keys.command(j): command(joint=j) for j in JOINTS}}
    frames = itertools.count()

    @fuzz(20)
    @given(seen=st.integers(10, 14), kinds=st.lists(st.sampled_from(["position", "velocity", "hold"]), min_size=4,
                                                     max_size=4),
           values=st.lists(extreme(MAX_COMMAND), min_size=4, max_size=4),
           flows=st.tuples(extreme(MAX_FLOW), extreme(MAX_FLOW)),
           bad=st.lists(st.tuples(st.sampled_from(sorted(inputs)), st.data()), max_size=10),
           mislabelled=st.lists(st.sampled_from(sorted(inputs)), max_size=2),
           rng=SEEDED)
    def example(seen, kinds, values, flows, bad, mislabelled, rng):
        runs.append(1)
        before = svc.config()
        n = len(categories)
        payloads = {key: [d.draw(bad_payload(inputs[key])) for kk, d in bad if kk == key] for key in inputs}
        for key in mislabelled:
            wrong = observation(0, "right" if key.endswith("left/target") else "left") if key.startswith("vision") \
                else command(0, "tilt" if "/pan/" in key else "pan")
            payloads[key].append(codec.encode(wrong))
        frames_of_gesture = [next(frames) for _ in range(seen + 4)]  # seen, then a blank period
        for i, k in enumerate(frames_of_gesture):
            visible = i < seen
            goods: dict[str, list[bytes]] = {}
            for eye in EYES:
                goods[keys.target(eye)] = [codec.encode(TargetObservation(
                    t=k / 30, frame=k, eye=eye, seen=visible, centroid=(240.0, 240.0) if visible else None,
                    target_flow=(flows[0] * rng.random(), flows[1]) if visible else (0.0, 0.0)))]
            for j, kind, value in zip(JOINTS, kinds, values, strict=True):
                goods[keys.command(j)] = [codec.encode(JointCommand(
                    t=k / 30, frame=k, joint=j, kind=kind, value=value * rng.choice([1.0, -1.0, 0.5]),
                    mode="adaptive"))]
            for key in inputs:
                mine = payloads[key] if i == 0 else []
                for payload in interleave(rng, mine, goods[key]):
                    svc.put(key, payload)
        reply = svc.config()
        for key in inputs:
            assert reply.dropped.get(svc.key(key), 0) - before.dropped.get(svc.key(key), 0) == len(payloads[key]), key
        assert reply.params["gestures"] == before.params["gestures"] + 1
        assert [c.frame for c in categories[n:]] == [frames_of_gesture[seen - 1]]

    runs: list[int] = []
    example()
    assert len(runs) >= 20, f"only {len(runs)} examples ran"
    assert svc.stop() == 0


# ------------------------------------------------------------------------------ oracle


@pytest.mark.parametrize("source", ["truth", "vision"])
def test_oracle_drops_bad_inputs_and_every_command_it_sends_is_within_the_joint_limits(source):
    from escher.services.optics.kinematics import HeadConfig
    from escher.services.oracle import service as oracle_service

    limits = HeadConfig().limits
    args = parse(oracle_service, "--joint", "tilt", "--input", source)
    svc = Running("oracle-tilt", HEAD, lambda node: oracle_service.run(node, args))
    commands: list[JointCommand] = []
    svc.subscribe(keys.command("tilt"), lambda _k, p: commands.append(codec.decode(p, JointCommand)))
    inputs = {keys.TRUTH: truth()} if source == "truth" else {
        keys.JOINTS: joint_state(), **{keys.target(e): observation(eye=e) for e in EYES}}
    frames = itertools.count()
    pixel = st.none() | st.tuples(extreme(MAX_PIXELS), extreme(MAX_PIXELS))
    angles = st.fixed_dictionaries({j: extreme(MAX_ANGLE) for j in JOINTS})

    @fuzz(30)
    @given(pixels=st.tuples(pixel, pixel), q=angles, no_joints=st.booleans(),
           bad=st.lists(st.tuples(st.sampled_from(sorted(inputs)), st.data()), max_size=6),
           rng=SEEDED)
    def example(pixels, q, no_joints, bad, rng):
        runs.append(1)
        k = next(frames)
        before = svc.config()
        payloads = {key: [d.draw(bad_payload(inputs[key])) for kk, d in bad if kk == key] for key in inputs}
        if source == "truth":
            eyes = {e: EyeTruth(visible=p is not None, horizontal=0.0, vertical=0.0, eccentricity=0.0, distance=1.0,
                                pixel=p) for e, p in zip(EYES, pixels, strict=True)}
            goods = {keys.TRUTH: [GroundTruth(t=k / 30, frame=k, present=True, eyes=eyes, joints=q)]}
            if no_joints:  # valid (a real head has no truth), but useless to the oracle: refused
                payloads[keys.TRUTH].append(codec.encode(GroundTruth(t=k / 30, frame=k, present=True, eyes=eyes)))
        else:
            goods = {keys.JOINTS: [JointState(t=k / 30, frame=k, joints={j: JointReading(q=v, qdot=0.0)
                                                                          for j, v in q.items()})]}
            for e, p in zip(EYES, pixels, strict=True):
                goods[keys.target(e)] = [TargetObservation(t=k / 30, frame=k, eye=e, seen=p is not None, centroid=p)]
        n = len(commands)
        for key in inputs:
            for payload in interleave(rng, payloads[key], [codec.encode(m) for m in goods[key]]):
                svc.put(key, payload)
        reply = svc.config()
        for key in inputs:
            assert reply.dropped.get(svc.key(key), 0) - before.dropped.get(svc.key(key), 0) == len(payloads[key])
        assert [c.frame for c in commands[n:]] == [k]
        cmd = commands[-1]
        assert cmd.kind == "hold" or limits["tilt"].lower <= cmd.value <= limits["tilt"].upper, cmd

    runs: list[int] = []
    example()
    assert len(runs) >= 20, f"only {len(runs)} examples ran"
    assert svc.stop() == 0


# ------------------------------------------------------------------------------ recorder


def test_recorder_drops_only_what_no_schema_reads_and_records_the_rest_byte_for_byte(tmp_path):
    from escher.services.recorder import service as recorder_service
    from escher.services.recorder.read import Report, read_messages

    out = tmp_path / "fuzz.mcap"
    args = parse(recorder_service, "-o", str(out), "--keys", f"escher/{HEAD}/**", "--flush-interval", "0")
    svc = Running("recorder", HEAD, lambda node: recorder_service.run(node, args))
    examples = list(EXAMPLES.values())
    on_keys = [keys.command("pan"), keys.camera("left"), keys.JOINTS, keys.CLOCK, "no/such/key"]
    recorded: list[tuple[str, bytes]] = []
    t = itertools.count(1)

    @fuzz(30)
    @given(bad=st.lists(st.tuples(st.sampled_from(on_keys), st.sampled_from(range(len(examples))), st.data()),
                        max_size=8),
           good=st.lists(st.tuples(st.sampled_from(on_keys), st.sampled_from(range(len(examples)))), max_size=4),
           rng=SEEDED)
    def example(bad, good, rng):
        runs.append(1)
        before = svc.config()
        payloads = [(key, d.draw(bad_payload(examples[i], ANY_SCHEMA_MUTATIONS))) for key, i, d in bad]
        goods = []
        for key, i in good:  # valid messages, any schema on any key; time only goes forwards
            message = examples[i].model_copy(update={"t": float(next(t))} if hasattr(examples[i], "t") else {})
            goods.append((key, codec.encode(message)))
        for key, payload in interleave(rng, payloads, goods):
            svc.put(key, payload)
        reply = svc.config()
        for key in on_keys:
            expected = sum(1 for kk, _ in payloads if kk == key)
            assert reply.dropped.get(svc.key(key), 0) - before.dropped.get(svc.key(key), 0) == expected, key
        assert reply.params["messages"] - before.params["messages"] == len(goods)
        assert reply.params["dropped"] - before.params["dropped"] == len(payloads)
        recorded.extend((svc.key(k), p) for k, p in goods)

    runs: list[int] = []
    example()
    assert len(runs) >= 20, f"only {len(runs)} examples ran"
    assert svc.stop() == 0
    report = Report(out)
    assert [(r.key, r.payload) for r in read_messages(out, report)] == recorded
    assert report.complete


def test_recorder_keeps_recording_when_the_plant_clock_goes_back_without_rotation(tmp_path):
    """A restarted plant (or a stray clock) starts a new file; without rotation the output
    name is taken, so the next one is <stem>_001.mcap, and nothing is lost."""
    from escher.services.recorder.core import Recorder, RecorderSettings

    recorder = Recorder(RecorderSettings(output=tmp_path / "r.mcap"))
    stamps = [0.0, 5.0, 1.0, 2.0]
    for i, t in enumerate(stamps):
        assert recorder.add(f"escher/{HEAD}/clock", codec.encode(clock(i).model_copy(update={"t": t})), 0)
    assert recorder.close() == [tmp_path / "r.mcap", tmp_path / "r_001.mcap"]
    assert recorder.messages == len(stamps) and not recorder.dropped


# ------------------------------------------------------------------------------ view


def test_view_drops_bad_inputs_on_every_key_and_takes_every_valid_one():
    """The view has no config queryable: its node's counts, checked behind a barrier."""
    from escher.services.view.service import ViewOptions
    from escher.services.view.service import run as view_run

    svc = Running("view", HEAD, lambda node: view_run(node, ViewOptions()))
    inputs = {**{keys.camera(e): small_frame(eye=e) for e in EYES},
              **{keys.target(e): observation(eye=e) for e in EYES},
              keys.diagnostics("pan"): EXAMPLES[FelDiagnostics], keys.diagnostics("tilt"): EXAMPLES[FelDiagnostics]}
    valid = {"frames": 0, "observations": 0, "diagnostics": 0}

    def good(key: str, k: int) -> tuple[bytes, str]:
        if key.startswith("plant/camera"):
            return codec.encode(small_frame(k, key.rsplit("/", 1)[1], width=3 + k % 5, height=1 + k % 7)), "frames"
        if key.startswith("vision"):
            return codec.encode(observation(k, key.split("/")[1])), "observations"
        return codec.encode(EXAMPLES[FelDiagnostics].model_copy(update={"frame": k, "joint": key.split("/")[1]})), \
            "diagnostics"

    @fuzz(30)
    @given(bad=st.lists(st.tuples(st.sampled_from(sorted(inputs)), st.data()), max_size=10),
           goods=st.lists(st.sampled_from(sorted(inputs)), min_size=1, max_size=4), rng=SEEDED)
    def example(bad, goods, rng):
        runs.append(1)
        before = dict(svc.node.stats.dropped)
        payloads = {key: [d.draw(bad_payload(inputs[key])) for kk, d in bad if kk == key] for key in inputs}
        for key in payloads:
            if key == keys.target("left"):  # valid, but the right eye's
                payloads[key].append(codec.encode(observation(1, "right")))
        for i, key in enumerate(goods):
            payload, kind = good(key, len(runs) * 10 + i)
            for p in interleave(rng, payloads[key], [payload]):
                svc.put(key, p)
            payloads[key] = []
            valid[kind] += 1
            svc.barrier()  # cameras are latest-only: hand each frame over before the next
        for key, rest in payloads.items():
            for p in rest:
                svc.put(key, p)
        svc.barrier()
        sent = {key: sum(1 for kk, _ in bad if kk == key) + (key == keys.target("left")) for key in inputs}
        for key in inputs:
            assert svc.node.stats.dropped.get(svc.key(key), 0) - before.get(svc.key(key), 0) == sent[key], key

    runs: list[int] = []
    example()
    assert len(runs) >= 20, f"only {len(runs)} examples ran"
    stats = svc.stop()
    assert (stats.frames, stats.observations, stats.diagnostics) == (
        valid["frames"], valid["observations"], valid["diagnostics"])
