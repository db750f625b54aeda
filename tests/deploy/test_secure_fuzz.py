"""A property of deploy/secure.yaml: an identity that is logged in but entitled to nothing
that steers the head cannot steer it, nor stop it.

Hypothesis draws batches of inputs to the controllers, sent as that identity into a live
lockstep head (router, plant, vision and fel-pan): target observations, joint states,
memory prototypes and commands, on their keys and on wildcards over them, as valid
messages and as garbage; liveliness and lockstep tokens in others' names, for joints
that do not exist, and on wildcards, held for the batch and then withdrawn. After every
batch the plant still advances with no missed answer and no realtime pacing, and fel-pan
is still alive. At the end, the attacked run's joint angles are compared, frame by frame,
with a run of the same seed that nobody attacked: lockstep runs are bit-identical, so
any difference is the attack's.
"""

from __future__ import annotations

import os
import signal
import subprocess
import threading
import time
import uuid
from pathlib import Path

import pytest
from escher_support import escher_command, free_port, wait_for_port, wait_for_token
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from escher import security
from escher.bus import ZenohBus
from escher.node import query_config
from escher.schemas.codec import decode, encode
from escher.schemas.messages import JOINTS, JointCommand, JointState, Prototype, TargetObservation
from escher.zconf import ZenohSettings

pytestmark = pytest.mark.system

ROOT = Path(__file__).resolve().parents[2]
FILE = ROOT / "deploy" / "secure.yaml"
# Logged in, entitled to nothing that reaches fel-pan or the pan (fel-tilt commands tilt,
# which has no controller here, so the plant never waits for it).
UNENTITLED = ("view", "recorder", "operator", "launcher", "fel-tilt")
EXAMPLES = 30


@pytest.fixture(scope="module")
def material(tmp_path_factory: pytest.TempPathFactory) -> security.Material:
    return security.make(tmp_path_factory.mktemp("secrets") / "material", hosts=[])


def _session(material: security.Material, identity: str, endpoint: str) -> ZenohBus:
    return ZenohBus.open(ZenohSettings(connect=[endpoint], config_file=material.config(identity),
                                       connect_timeout_ms=3000))


class Head:
    """A lockstep secure head (router, plant, vision, fel-pan), seeded, and a recording of
    every joint state the plant publishes."""

    def __init__(self, material: security.Material, tmp: Path, name: str) -> None:
        port = free_port()
        self.head = f"t{uuid.uuid4().hex[:8]}"
        self.endpoint = f"tls/localhost:{port}"
        env = dict(os.environ, ESCHER_SECRETS=str(material.folder), ESCHER_PORT=str(port),
                   ESCHER_HEAD=self.head, ESCHER_STATE_DIR=str(tmp / f"state-{name}"),
                   ESCHER_PARTICIPANTS="1", ESCHER_CLOCK="lockstep",
                   ESCHER_STIMULUS="smooth_light")
        self.proc = subprocess.Popen(
            escher_command("up", str(FILE), "router", "plant", "vision", "fel-pan", "-t", "5"),
            env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, start_new_session=True)
        self.states: dict[int, JointState] = {}
        self.newest: JointState | None = None
        self._lock = threading.Lock()
        self.watcher: ZenohBus | None = None
        wait_for_port(f"tcp/127.0.0.1:{port}", self.proc, timeout=60)
        self.watcher = _session(material, "operator", self.endpoint)
        self._handle = self.watcher.subscribe(f"escher/{self.head}/plant/joints", self._on)
        assert wait_for_token(self.watcher, f"escher/{self.head}/lockstep/pan/fel-pan", timeout=120)

    def _on(self, _key: str, payload: bytes) -> None:
        state = decode(payload, JointState)
        with self._lock:
            self.states.setdefault(state.frame, state)
            self.newest = state

    def frame(self) -> int:
        with self._lock:
            return -1 if self.newest is None else self.newest.frame

    def plant(self) -> dict:
        assert self.watcher is not None
        return dict(query_config(self.watcher, self.head, "plant", timeout=20).params)

    def advances(self, timeout: float = 60) -> None:
        start, deadline = self.frame(), time.monotonic() + timeout
        while self.frame() <= start + 2:
            assert time.monotonic() < deadline, f"the plant stopped at frame {self.frame()}"
            time.sleep(0.05)

    def stop(self) -> str:
        if self.watcher is not None:
            self._handle.undeclare()
            self.watcher.close()
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGTERM)
        out, _ = self.proc.communicate(timeout=60)
        return out.decode(errors="replace")


# --------------------------------------------------------------------------- strategies
px = st.floats(-240.0, 240.0, allow_nan=False)
small = st.floats(-5.0, 5.0, allow_nan=False)
ahead = st.integers(0, 6)  # frames after the newest one the attacker has seen


@st.composite
def puts(draw):
    """(relative key, payload maker taking (newest state) -> bytes)."""
    what = draw(st.sampled_from(["observation", "prototype", "joints", "command", "garbage"]))
    offset = draw(ahead)
    if what == "observation":
        eye = draw(st.sampled_from(["left", "right"]))
        seen, cx, cy = draw(st.booleans()), draw(px), draw(px)

        def make(s: JointState) -> bytes:
            f = s.frame + offset
            return encode(TargetObservation(t=f / 30, frame=f, eye=eye, seen=seen,
                                            centroid=(cx + 240, cy + 240) if seen else None,
                                            error=(cx, cy), target_flow=(cx * 3, cy * 3)))
        return f"vision/{eye}/target", make
    if what == "prototype":
        values = draw(st.lists(small, min_size=1, max_size=40))
        per, kind = draw(st.integers(1, 40)), draw(st.sampled_from(["velocity", "position"]))

        def make(s: JointState) -> bytes:
            f = s.frame + offset
            return encode(Prototype(t=f / 30, frame=f, joint="pan", class_id=0, kind=kind,
                                    values=values, frames_per_sample=per, gate_learning=True))
        return "memory/prototype/pan", make
    if what == "joints":
        qs = draw(st.lists(st.floats(-1.0, 1.0), min_size=len(JOINTS), max_size=len(JOINTS)))

        def make(s: JointState) -> bytes:
            joints = {j: r.model_copy(update={"q": q}) for (j, r), q in zip(s.joints.items(), qs, strict=True)}
            return encode(s.model_copy(update={"frame": s.frame + offset, "joints": joints}))
        return "plant/joints", make
    if what == "command":
        value = draw(small)

        def make(s: JointState) -> bytes:
            return encode(JointCommand(t=s.t, frame=s.frame + offset, joint="pan", kind="position",
                                       value=value, mode="linear"))
        return "joint/pan/command", make
    garbage = draw(st.binary(max_size=64))
    return draw(st.sampled_from(["vision/left/target", "memory/prototype/pan", "plant/joints"])), (
        lambda s: garbage)


tokens = st.sampled_from(["lockstep/pan/fel-pan", "lockstep/pan/view", "lockstep/tilt/fel-tilt",
                          "lockstep/neck/x", "lockstep/*/*", "alive/fel-pan", "alive/plant",
                          "alive/vision", "alive/*", "**"])
actions = st.lists(st.tuples(st.sampled_from(UNENTITLED),
                             st.one_of(st.tuples(st.just("put"), puts(), st.integers(0, 2)),
                                       st.tuples(st.just("token"), tokens, st.just(0)))),
                   min_size=1, max_size=6)


def test_an_unentitled_identity_neither_steers_nor_stops_the_head(material: security.Material,
                                                                 tmp_path: Path) -> None:
    attacked = Head(material, tmp_path, "attacked")
    sessions: dict[str, ZenohBus] = {}
    publishers: dict[tuple[str, str], object] = {}
    sent: dict[str, int] = {}  # what went out, by key family: the property is not vacuous
    log = ""
    try:
        attacked.advances()
        for identity in UNENTITLED:
            sessions[identity] = _session(material, identity, attacked.endpoint)

        def publisher(identity: str, expr: str):
            if (identity, expr) not in publishers:
                pub = sessions[identity].session.declare_publisher(expr)
                deadline = time.monotonic() + 20
                while not pub.matching_status.matching:
                    assert time.monotonic() < deadline, f"no subscriber for {expr} is visible"
                    time.sleep(0.02)
                publishers[(identity, expr)] = pub
            return publishers[(identity, expr)]

        @settings(max_examples=EXAMPLES, deadline=None, derandomize=True, database=None,
                  suppress_health_check=list(HealthCheck))
        @given(actions)
        def attack(batch) -> None:
            before = attacked.plant()
            held = []
            try:
                for identity, (kind, what, variant) in batch:
                    if kind == "token":
                        held.append(sessions[identity].token(f"escher/{attacked.head}/{what}"))
                        sent[what.split("/")[0]] = sent.get(what.split("/")[0], 0) + 1
                        continue
                    relative, make = what
                    expr = (f"escher/{attacked.head}/{relative}", f"escher/*/{relative}",
                            f"escher/{attacked.head}/**")[variant]
                    with attacked._lock:
                        newest = attacked.newest
                    assert newest is not None
                    publisher(identity, expr).put(make(newest))
                    sent[relative] = sent.get(relative, 0) + 1
                for identity in {i for i, _ in batch}:  # every batch routed (in order per link)
                    assert query_config(sessions[identity], attacked.head, "plant", timeout=20).ok
                attacked.advances()
            finally:
                for handle in held:
                    handle.undeclare()
            # Withdrawn too: still no pacing, no miss, fel-pan answering.
            attacked.advances()
            plant = attacked.plant()  # (the stack lives on from batch to batch: compare)
            assert (plant["misses"], plant["paced"]) == (before["misses"], before["paced"]), plant
            assert attacked.watcher is not None
            assert attacked.watcher.alive(f"escher/{attacked.head}/alive/fel-pan", timeout=5)

        attack()
    finally:
        for pub in publishers.values():
            pub.undeclare()  # type: ignore[attr-defined]
        for bus in sessions.values():
            bus.close()
        log = attacked.stop()
    last = max(attacked.states)
    assert last > 30, log[-3000:]
    assert set(sent) >= {"vision/left/target", "vision/right/target", "memory/prototype/pan",
                         "plant/joints", "joint/pan/command", "lockstep", "alive"}, sent
    reference = Head(material, tmp_path, "reference")
    try:
        deadline = time.monotonic() + 600
        while reference.frame() < last:
            assert time.monotonic() < deadline, "the reference run did not catch up"
            time.sleep(0.1)
    finally:
        reference.stop()
    frames = sorted(set(attacked.states) & set(reference.states))
    assert len(frames) > 0.9 * last, (len(frames), last)  # (a watcher may drop none in lockstep)
    moved = [(f, j) for f in frames for j in JOINTS
             if attacked.states[f].joints[j].q != reference.states[f].joints[j].q]
    assert not moved, f"joints moved differently under attack, first at {moved[:5]}"
