"""Several heads in one Zenoh network: no crosstalk, and each head runs as it would alone.

Two heads, each a full stack (plant in lockstep, vision, four learning controllers, each
its own process), share one router. A test client subscribed to ``escher/**`` hears
everything the network carries. The strongest check: each head's every message (frames,
joint states, ground truth, observations, commands, diagnostics; all but the clock's
wall stamp) is bit for bit what the same head, seed and scenario publish alone on a
router of their own, so nothing of the other head reached any of its processes. Lockstep
makes that independent of CPU speed, and the answer timeout is long, so a loaded machine
slows the test but cannot change its results.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import signal
import subprocess
import threading
from collections import Counter, defaultdict
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest
from escher_support import Router, escher_command, free_port, wait_for_port, wait_for_token

from escher.bus import ZenohBus
from escher.node import query_config
from escher.schemas import codec
from escher.schemas.messages import EYES, JOINTS, Clock, FelDiagnostics, GroundTruth, JointCommand, JointState

FRAMES = 360  # 12 s of simulated time

#: every key a head's stack publishes on, relative to ``escher/<head>/``
HEAD_KEYS = {"clock", "plant/joints", "plant/truth", *(f"plant/camera/{e}" for e in EYES),
             *(f"vision/{e}/target" for e in EYES), *(f"joint/{j}/command" for j in JOINTS),
             *(f"joint/{j}/diagnostics" for j in JOINTS)}
#: keys this test's own client may not hear in full: it is no lockstep participant, so
#: publishers drop towards it when it falls behind (docs/ARCHITECTURE.md, "Congestion"),
#: which on a loaded machine it does with three heads' camera frames; vision, which is
#: waited for, gets every one (its answers are checked in full)
LOSSY = {f"plant/camera/{e}" for e in EYES}
SERVICES = ("vision", *(f"fel-{j}" for j in JOINTS))
_STOPPED = re.compile(r"stopped at frame (\d+): (\d+) misses, (\d+) late, (\d+) stale, (\d+) refused")


@dataclass(repr=False)
class Heard:
    """Everything one client heard on ``escher/**``: per key, one digest per frame."""

    digests: dict[str, list[tuple[int, str]]] = field(default_factory=lambda: defaultdict(list))
    truth: dict[str, list[GroundTruth]] = field(default_factory=lambda: defaultdict(list))
    commands: dict[str, list[JointCommand]] = field(default_factory=lambda: defaultdict(list))
    diagnostics: dict[str, list[FelDiagnostics]] = field(default_factory=lambda: defaultdict(list))
    joints: dict[str, list[JointState]] = field(default_factory=lambda: defaultdict(list))
    lock: threading.Lock = field(default_factory=threading.Lock)
    progress: dict[str, int] = field(default_factory=dict)  # head -> last clock frame
    moved: threading.Condition = field(default_factory=threading.Condition)

    def on_sample(self, key: str, payload: bytes) -> None:
        parts = key.split("/")
        head, rel = parts[1], "/".join(parts[2:])
        if rel == "clock":
            clock = codec.decode(payload, Clock)
            frame = clock.frame
            # The wall stamp is the one field that is not a function of the seed.
            payload = json.dumps(clock.model_dump(mode="json", exclude={"wall"}), sort_keys=True).encode()
            with self.moved:
                self.progress[head] = frame
                self.moved.notify_all()
        elif rel.startswith("plant/camera/"):
            frame = json.loads(codec._split(payload)[0])["frame"]  # the header only; the digest takes it all
        else:
            frame = json.loads(payload)["frame"]
            if rel == "plant/truth":
                self.truth[head].append(codec.decode(payload, GroundTruth))
            elif rel == "plant/joints":
                self.joints[head].append(codec.decode(payload, JointState))
            elif rel.endswith("/command"):
                self.commands[head].append(codec.decode(payload, JointCommand))
            elif rel.endswith("/diagnostics"):
                self.diagnostics[head].append(codec.decode(payload, FelDiagnostics))
        digest = hashlib.sha256(payload).hexdigest()
        with self.lock:
            self.digests[key].append((frame, digest))
        with self.moved:
            self.moved.notify_all()

    def __repr__(self) -> str:
        return f"Heard(last frames {self.progress})"

    def wait_frame(self, head: str, frame: int, timeout: float) -> bool:
        with self.moved:
            return self.moved.wait_for(lambda: self.progress.get(head, -1) >= frame, timeout)

    def counts(self, head: str) -> dict[str, int]:
        prefix = f"escher/{head}/"
        with self.lock:
            return {k[len(prefix):]: len(v) for k, v in self.digests.items() if k.startswith(prefix)}

    def wait_complete(self, head: str, frames: int, timeout: float) -> dict[str, int]:
        """Wait until every key of the head has carried ``frames`` messages (the last
        commands and diagnostics may still be on their way when the plant exits)."""
        with self.moved:
            self.moved.wait_for(lambda: _complete(self.counts(head), frames), timeout)
        return self.counts(head)

    def head_keys(self, head: str) -> set[str]:
        prefix = f"escher/{head}/"
        return {k[len(prefix):] for k in self.digests if k.startswith(prefix)}

    def fingerprint(self, head: str) -> dict[str, str]:
        """Per head-relative key (but the :data:`LOSSY` ones), one digest of all its
        messages in frame order."""
        prefix = f"escher/{head}/"
        out = {}
        with self.lock:
            for key, items in self.digests.items():
                if key.startswith(prefix) and key[len(prefix):] not in LOSSY:
                    out[key[len(prefix):]] = hashlib.sha256("".join(d for _, d in sorted(items)).encode()).hexdigest()
        return out

    def frames(self, head: str, rel: str) -> dict[int, str]:
        """The digest of each frame heard on one key of the head."""
        with self.lock:
            return dict(self.digests.get(f"escher/{head}/{rel}", []))


def _complete(counts: dict[str, int], frames: int) -> bool:
    """Every key heard, each once per frame (a :data:`LOSSY` one at most once)."""
    return counts.keys() == HEAD_KEYS and all(
        0 < n <= frames if k in LOSSY else n == frames for k, n in counts.items())


def _same_frames(x: dict[int, str], y: dict[int, str]) -> bool:
    """Two runs' camera frames agree on every frame both were heard on."""
    common = x.keys() & y.keys()
    return bool(common) and all(x[f] == y[f] for f in common)


@contextmanager
def extra_router(tmp_path: Path, name: str):
    """A router of its own (on its own port) for a head that runs alone."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with open(tmp_path / f"{name}.log", "wb") as log:
        proc = subprocess.Popen(escher_command("router", "--listen", endpoint, "--head", name),
                                stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
    router = Router(endpoint, name, proc)
    try:
        wait_for_port(endpoint, proc)
        yield router
    finally:
        _stop([proc])


def _stop(procs: list[subprocess.Popen]) -> None:
    for p in procs:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGTERM)
    for p in procs:
        try:
            p.wait(10)
        except subprocess.TimeoutExpired:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()


class HeadStack:
    """Vision and four controllers of one head (started at once), then its plant."""

    def __init__(self, router: Router, head: str, seed: int, mode: str, state_dir: Path, logs: Path) -> None:
        self.router, self.head, self.seed, self.logs = router, head, seed, logs
        self.env = {**router.env(ESCHER_STATE_DIR=str(state_dir), ESCHER_LOG_LEVEL="INFO"), "ESCHER_HEAD": head}
        self.procs: list[subprocess.Popen] = []
        self.plant: subprocess.Popen | None = None
        self._start("vision", "run", "vision")
        for j in JOINTS:
            self._start(f"fel-{j}", "run", "fel", "--joint", j, "--seed", str(seed), "--mode", mode)

    def _start(self, name: str, *argv: str) -> subprocess.Popen:
        with open(self.logs / f"{self.head}-{name}.log", "wb") as log:
            proc = subprocess.Popen(escher_command(*argv, "--head", self.head), env=self.env, stdout=log,
                                    stderr=subprocess.STDOUT, start_new_session=True)
        self.procs.append(proc)
        return proc

    def log(self, name: str) -> str:
        return (self.logs / f"{self.head}-{name}.log").read_text(errors="replace")

    def wait_ready(self, bus: ZenohBus) -> None:
        for service in SERVICES:
            assert wait_for_token(bus, f"escher/{self.head}/alive/{service}", timeout=60), \
                f"{self.head}/{service} not up:\n{self.log(service)[-2000:]}"

    def start_plant(self) -> None:
        self.plant = self._start("plant", "run", "plant", "--clock", "lockstep", "--stimulus", "smooth_light",
                                 "--seed", str(self.seed), "--frames", str(FRAMES), "--participants", "4",
                                 "--answer-timeout", "30")

    def finish(self, timeout: float) -> dict[str, int]:
        """Wait for the plant to end its run; its own counts from its last log line."""
        assert self.plant is not None
        code = self.plant.wait(timeout)
        text = self.log("plant")
        assert code == 0, text[-2000:]
        m = _STOPPED.search(text)
        assert m, text[-2000:]
        return dict(zip(("frames", "misses", "late", "stale", "refused"), map(int, m.groups()), strict=True))

    def stop(self) -> None:
        """SIGTERM: each controller saves its checkpoint on the way out."""
        _stop(self.procs)


def run_heads(routers: list[Router], heads: list[tuple[str, int, str]], tmp_path: Path, tag: str,
              check_received: bool = False):
    """Start every head (head i on ``routers[i]``; several may share one), run them to the
    end together, and return what was heard, the plants' counts and (``check_received``)
    each service's received-key counts from its config queryable."""
    state = tmp_path / f"state-{tag}"
    logs = tmp_path / f"logs-{tag}"
    logs.mkdir()
    heard = Heard()
    received: dict[str, dict[str, dict[str, int]]] = defaultdict(dict)
    with ExitStack() as cleanup:
        buses = {}
        for r in routers:
            if r.endpoint not in buses:
                bus = r.client()
                cleanup.callback(bus.close)
                handle = bus.subscribe("escher/**", heard.on_sample)
                cleanup.callback(handle.undeclare)
                buses[r.endpoint] = bus
        stacks = [HeadStack(r, h, seed, mode, state, logs) for r, (h, seed, mode) in zip(routers, heads, strict=True)]
        for s in stacks:
            cleanup.callback(s.stop)
        for s in stacks:
            s.wait_ready(buses[s.router.endpoint])
        for s in stacks:
            s.start_plant()
        if check_received:
            # Ask every service of every head, plant included, what it has received so far.
            for s in stacks:
                assert heard.wait_frame(s.head, FRAMES // 2, timeout=120), \
                    f"{s.head} stalled at frame {heard.progress.get(s.head)}:\n{s.log('plant')[-1500:]}"
            for s in stacks:
                for service in ("plant", *SERVICES):
                    reply = query_config(buses[s.router.endpoint], s.head, service, timeout=10)
                    received[s.head][service] = dict(reply.received)
        counts = {s.head: s.finish(timeout=240) for s in stacks}
        for s in stacks:
            # One message per key and frame, none missing, none extra (nor from elsewhere).
            assert _complete(heard.wait_complete(s.head, FRAMES, timeout=20), FRAMES), s.head
        for s in stacks:
            s.stop()
    return heard, counts, received, state


def rms_error_deg(truths: list[GroundTruth], start: int, stop: int) -> float:
    """RMS over both eyes of the light's true angle from the optical axis, frames [start, stop)."""
    ecc = [t.eyes[e].eccentricity for t in truths if start <= t.frame < stop for e in EYES if t.eyes[e].visible]
    return float(np.degrees(np.sqrt(np.mean(np.square(ecc)))))


@pytest.mark.timeout(400)
def test_three_heads_share_a_router_without_crosstalk(router, head, tmp_path):
    # a and b learn, on different lights (seeds) from different initial weights; c is the
    # reflex alone on a's light, the baseline a's learning must beat.
    a, b, c = f"{head}a", f"{head}b", f"{head}c"
    heads = [(a, 1, "adaptive"), (b, 2, "adaptive"), (c, 1, "linear")]
    names = [a, b, c]
    together, counts, received, state = run_heads([router] * 3, heads, tmp_path, "together", check_received=True)

    # 1. The network carried exactly the heads' keys, nothing outside their prefixes.
    assert {k.split("/")[1] for k in together.digests} == set(names)
    for h in names:
        assert together.head_keys(h) == HEAD_KEYS, h

    # 2. What each service received came from its own head only (its node counts per key).
    assert set(received) == set(names)
    for h, services in received.items():
        assert set(services) == {"plant", *SERVICES}
        for service, keys_ in services.items():
            assert keys_, f"{h}/{service} received nothing"
            foreign = [k for k in keys_ if not k.startswith(f"escher/{h}/")]
            assert not foreign, f"{h}/{service} received {foreign}"
        assert set(services["plant"]) == {f"escher/{h}/joint/{j}/command" for j in JOINTS}

    # 3. Each plant was answered exactly once per joint and frame, by its own controllers:
    #    no miss, no stale or refused command (another head's command would be one).
    for h in names:
        assert counts[h] == {"frames": FRAMES, "misses": 0, "late": 0, "stale": 0, "refused": 0}, (h, counts[h])
        assert Counter((m.joint, m.frame) for m in together.commands[h]) == \
            Counter((j, k) for j in JOINTS for k in range(FRAMES)), h
        t_of = {m.frame: m.t for m in together.joints[h]}  # a command answers its own head's frame
        assert all(m.t == t_of[m.frame] for m in together.commands[h]), h
        modes = {m.mode for m in together.commands[h]}
        assert modes == {"linear" if h == c else "adaptive"}, (h, modes)

    # 4. The heads differ in every stream but the clock (the same frames and times, once
    #    its wall stamp is left out), so one head's messages in another would show.
    prints = {h: together.fingerprint(h) for h in names}
    for x, y in ((a, b), (a, c), (b, c)):
        assert [k for k in HEAD_KEYS - LOSSY if prints[x][k] == prints[y][k]] == ["clock"], (x, y)
        assert not any(_same_frames(together.frames(x, k), together.frames(y, k)) for k in LOSSY), (x, y)
    pose = {h: np.array([[m.joints[j].q for j in JOINTS] for m in together.joints[h]]) for h in names}
    assert np.abs(pose[a] - pose[b]).max() > np.radians(2.0), "a and b moved alike"

    # 5. The learning heads learned: their networks took over most of each command, their
    #    tracking error fell, and on the same light a tracks better than the reflex alone.
    for h in (a, b):
        last = {d.joint: d for d in together.diagnostics[h] if d.frame == FRAMES - 1}
        assert set(last) == set(JOINTS) and all(d.learning for d in last.values()), last
        assert min(d.dominance for d in last.values()) > 0.3, last  # an EMA from 0; small initial weights
    last_c = [d for d in together.diagnostics[c] if d.frame == FRAMES - 1]
    assert last_c and all(d.dominance == 0 and not d.learning for d in last_c), last_c
    error = {h: (rms_error_deg(together.truth[h], 30, FRAMES // 3),
                 rms_error_deg(together.truth[h], 2 * FRAMES // 3, FRAMES)) for h in names}
    for h in (a, b):
        assert error[h][1] < 0.8 * error[h][0], f"{h}: tracking error {error[h]} deg (early, late)"
    assert error[a][1] < 0.8 * error[c][1], f"learning {error[a]} deg vs the reflex {error[c]} deg (early, late)"

    # 6. The controllers' checkpoints went to their own head's files in the shared state folder.
    saved = sorted(p.relative_to(state).as_posix() for p in state.rglob("*.npz"))
    expected = [f"checkpoints/{h}/fel-{j}{kind}.npz" for h in names for j in JOINTS for kind in ("", ".last-good")]
    assert set(saved) <= set(expected) and {f"checkpoints/{h}/fel-{j}.npz" for h in names for j in JOINTS} <= set(saved)
    for j in JOINTS:
        wa, wb = (np.load(state / "checkpoints" / h / f"fel-{j}.npz") for h in (a, b))
        weights = [k for k in wa.files if k in wb.files and wa[k].dtype.kind == "f" and wa[k].size > 1]
        assert weights and any(not np.array_equal(wa[k], wb[k]) for k in weights), j

    # 7. Bit for bit as alone: the same heads, each alone on a router of its own (all at
    #    once, to share the wall time), publish exactly what they published together.
    with ExitStack() as routers:
        own = [routers.enter_context(extra_router(tmp_path, f"{head}r{i}")) for i in range(len(names))]
        alone, alone_counts, _, _ = run_heads(own, heads, tmp_path, "alone")
    for h in names:
        assert alone_counts[h]["misses"] == 0, alone_counts[h]
        assert alone.fingerprint(h) == prints[h], \
            [k for k in HEAD_KEYS if alone.fingerprint(h).get(k) != prints[h].get(k)]
        assert all(_same_frames(alone.frames(h, k), together.frames(h, k)) for k in LOSSY), h
