"""The real service processes (``escher run NAME``) over a real router, blasted with a
fixed, seeded batch of malformed payloads (bad_payloads.seeded_batch: every mutation in
turn) on each key they subscribe to, through raw Zenoh puts. Afterwards each process is
still alive, its liveliness token is still there, its config queryable reports exactly
the dropped (and accepted) count of every key, it still answers valid input, and it
exits cleanly on SIGTERM. The plant's joints stay inside their limits throughout."""

from __future__ import annotations

import os
import signal
import subprocess
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from bad_payloads import ANY_SCHEMA_MUTATIONS, command, joint_state, observation, prototype, seeded_batch, small_frame
from escher_support import escher_command, wait_for_token

from escher.bus import ZenohBus
from escher.errors import EscherError
from escher.node import query_config
from escher.schemas import codec, keys
from escher.schemas.messages import EYES, JOINTS, MAX_COMMAND, Frame, JointCommand, JointState, TargetObservation

pytestmark = [pytest.mark.system, pytest.mark.timeout(240)]

N = 40  # malformed payloads per key


class Service:
    """One ``escher run`` process of the test's router and head."""

    def __init__(self, router, tmp_path: Path, name: str, *argv: str) -> None:
        self.router, self.name = router, name
        self.log = tmp_path / f"{name}.log"
        with open(self.log, "wb") as log:  # a file, not a pipe: a pipe nobody reads would fill and block
            self.proc = subprocess.Popen(escher_command("run", *argv), env=router.env(ESCHER_LOG_LEVEL="WARNING"),
                                         stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
        self.bus: ZenohBus = router.client()
        self.token = f"escher/{router.head}/alive/{name}"
        try:
            assert wait_for_token(self.bus, self.token, timeout=60), f"{name} did not come up:\n{self.output()}"
        except BaseException:
            self._kill()
            raise

    def key(self, relative: str) -> str:
        return f"escher/{self.router.head}/{relative}"

    def put(self, relative: str, payload: bytes) -> None:
        self.bus.put(self.key(relative), payload)  # a declared publisher that blocks, never drops

    def output(self) -> str:
        return self.log.read_text(errors="replace")[-3000:]

    def config(self, attempts: int = 6):
        """The config reply; a query that went unanswered (a loaded machine) is asked again."""
        for attempt in range(attempts):
            assert self.proc.poll() is None, f"{self.name} exited with {self.proc.returncode}:\n{self.output()}"
            try:
                return query_config(self.bus, self.router.head, self.name, timeout=10.0)
            except EscherError:
                if attempt == attempts - 1:
                    raise

    def counts_reach(self, expect: dict[str, tuple[int, int]], timeout: float = 90.0) -> dict[str, tuple[int, int]]:
        """Poll the config queryable until every key has at least its expected (dropped,
        received) counts; return what it reports then (the test asserts equality)."""
        deadline = time.monotonic() + timeout
        while True:
            assert self.proc.poll() is None, f"{self.name} exited with {self.proc.returncode}:\n{self.output()}"
            reply = self.config()
            got = {k: (reply.dropped.get(self.key(k), 0), reply.received.get(self.key(k), 0)) for k in expect}
            if all(g[0] >= e[0] and g[1] >= e[1] for g, e in zip(got.values(), expect.values(), strict=True)):
                self.check_alive()
                return got
            if time.monotonic() > deadline:
                return got
            time.sleep(0.05)  # polling counters that are still rising

    def check_alive(self) -> None:
        assert self.proc.poll() is None, f"{self.name} exited with {self.proc.returncode}:\n{self.output()}"
        # A liveliness subscriber with history reports a present token at once (a liveliness
        # query could time out on a loaded machine and look like an absent one).
        assert wait_for_token(self.bus, self.token, timeout=60), f"{self.name}'s liveliness token is gone"

    def stop(self) -> int:
        """SIGTERM; the exit code (the service must stop by itself). Whatever fails on
        the way, no process is left behind."""
        try:
            self.check_alive()
            self.proc.send_signal(signal.SIGTERM)
            return self.proc.wait(60)
        finally:
            self._kill()

    def _kill(self) -> None:
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGKILL)
            self.proc.wait()
        self.bus.close()


class Collect:
    """Decoded messages of one key expression, with a condition to wait for."""

    def __init__(self, bus: ZenohBus, keyexpr: str, cls) -> None:
        self.items: list = []
        self.cond = threading.Condition()
        self.cls = cls
        self.handle = bus.subscribe(keyexpr, self._on)

    def _on(self, _key: str, payload: bytes) -> None:
        with self.cond:
            self.items.append(codec.decode(payload, self.cls))
            self.cond.notify_all()

    def wait(self, predicate, timeout: float = 90.0) -> bool:
        with self.cond:
            return self.cond.wait_for(lambda: predicate(self.items), timeout)


def blast(svc: Service, relative: str, payloads: list[bytes]) -> None:
    for payload in payloads:
        svc.put(relative, payload)


def test_the_plant_process_drops_every_bad_command_and_keeps_its_joints_in_limits(router, tmp_path):
    from escher.services.optics.kinematics import HeadConfig

    limits = HeadConfig().limits
    svc = Service(router, tmp_path, "plant", "plant", "--clock", "realtime", "--stimulus", "fixed_light")
    states = Collect(svc.bus, svc.key(keys.JOINTS), JointState)
    try:
        assert states.wait(lambda s: len(s) >= 3), "no joint states before the blast"
        expect = {}
        for i, j in enumerate(JOINTS):
            other = JOINTS[(i + 1) % 4]
            bad = seeded_batch(command(joint=j), N, seed=100 + i) + [codec.encode(command(0, other))]
            extremes = [JointCommand(t=0.0, frame=0, joint=j, kind=kind, value=value)
                        for kind, value in [("position", MAX_COMMAND), ("velocity", -MAX_COMMAND), ("hold", 0.0),
                                            ("position", -MAX_COMMAND), ("velocity", MAX_COMMAND)]]
            blast(svc, keys.command(j), bad[:N // 2] + [codec.encode(extremes[0])] + bad[N // 2:]
                  + [codec.encode(m) for m in extremes[1:]])
            expect[keys.command(j)] = (len(bad), len(extremes))
        assert svc.counts_reach(expect) == expect
        # Then drive every joint into its lower limit, a saturated command per frame (a
        # velocity command lasts the watchdog's 200 ms), until all are there.
        reached = False
        for _ in range(600):
            n = len(states.items)
            for j in JOINTS:
                svc.put(keys.command(j), codec.encode(JointCommand(t=0.0, frame=0, joint=j, kind="velocity",
                                                                   value=-MAX_COMMAND)))
            assert states.wait(lambda s, n=n: len(s) > n), "the plant stopped publishing"
            last = states.items[-1].joints
            if all(abs(last[j].q - limits[j].lower) < 1e-6 for j in JOINTS):
                reached = True
                break
        assert reached, states.items[-1]
        svc.check_alive()
    finally:
        code = svc.stop()
    outside = [(s.frame, j, r.q) for s in states.items for j, r in s.joints.items()
               if not limits[j].lower <= r.q <= limits[j].upper]
    assert not outside, outside[:5]
    assert code == 0, svc.output()


def test_the_vision_process_drops_every_bad_frame_and_answers_the_next_good_one(router, tmp_path):
    svc = Service(router, tmp_path, "vision", "vision")
    answers = Collect(svc.bus, svc.key("vision/*/target"), TargetObservation)
    try:
        expect = {}
        for i, eye in enumerate(EYES):
            other = EYES[1 - i]
            wrong_eye = Frame(t=0.5, frame=7, eye=other, width=480, height=480, step=480, data=bytes(480 * 480))
            bad = seeded_batch(small_frame(eye=eye), N, seed=200 + i) + [codec.encode(wrong_eye)]
            refused = [codec.encode(small_frame(8, eye))]  # valid, but not the lens's size: the core refuses it
            image = np.random.default_rng(i).integers(0, 256, (480, 480), dtype=np.uint8)
            good = Frame(t=1.0, frame=999, eye=eye, width=480, height=480, step=480, data=image.tobytes())
            blast(svc, keys.camera(eye), bad + refused + [codec.encode(good)])
            expect[keys.camera(eye)] = (len(bad) + len(refused), len(refused) + 1)
        assert answers.wait(lambda a: {(o.eye, o.frame) for o in a} >= {("left", 999), ("right", 999)})
        assert svc.counts_reach(expect) == expect
        assert [o.frame for o in answers.items] == [999, 999]  # nothing else was ever answered
    finally:
        code = svc.stop()
    assert code == 0, svc.output()


def test_the_fel_process_drops_every_bad_input_and_still_answers_the_frame(router, tmp_path):
    svc = Service(router, tmp_path, "fel-pan", "fel", "--joint", "pan", "--checkpoint", "none")
    commands = Collect(svc.bus, svc.key(keys.command("pan")), JointCommand)
    try:
        inputs = {keys.JOINTS: (joint_state(0), []),
                  keys.target("left"): (observation(0, "left"), [observation(0, "right")]),
                  keys.target("right"): (observation(0, "right"), [observation(0, "left")]),
                  keys.prototype("pan"): (prototype(0, "pan"), [prototype(0, "tilt")])}
        expect = {}
        for i, (key, (example, mislabelled)) in enumerate(inputs.items()):
            bad = seeded_batch(example, N, seed=300 + i) + [codec.encode(m) for m in mislabelled]
            blast(svc, key, bad)
            expect[key] = (len(bad), 0)
        assert svc.counts_reach(expect) == expect
        # Then one valid frame: the controller answers it, as if nothing had happened.
        for key in (keys.JOINTS, keys.target("left"), keys.target("right")):
            svc.put(key, codec.encode(inputs[key][0]))
            expect[key] = (expect[key][0], 1)
        assert commands.wait(lambda c: len(c) >= 1)
        assert [c.frame for c in commands.items] == [0]
        assert svc.counts_reach(expect) == expect
    finally:
        code = svc.stop()
    assert code == 0, svc.output()


def test_the_memory_process_drops_every_bad_input_and_counts_it_per_key(router, tmp_path):
    svc = Service(router, tmp_path, "memory", "memory", "--state", "none")
    try:
        inputs = {**{keys.target(e): (observation(0, e), observation(0, EYES[1 - i])) for i, e in enumerate(EYES)},
                  **{keys.command(j): (command(0, j), command(0, JOINTS[(i + 1) % 4])) for i, j in enumerate(JOINTS)}}
        expect = {}
        for i, (key, (example, mislabelled)) in enumerate(inputs.items()):
            bad = seeded_batch(example, N, seed=400 + i) + [codec.encode(mislabelled)]
            blast(svc, key, bad[:7] + [codec.encode(example)] + bad[7:])
            expect[key] = (len(bad), 1)
        assert svc.counts_reach(expect) == expect
        assert svc.config().params["gestures"] == 0
    finally:
        code = svc.stop()
    assert code == 0, svc.output()


def test_the_recorder_process_drops_what_no_schema_reads_and_records_the_rest(router, tmp_path):
    from escher.services.recorder.read import Report, read_messages

    out = tmp_path / "blast.mcap"
    svc = Service(router, tmp_path, "recorder", "recorder", "-o", str(out), "--keys", f"escher/{router.head}/**")
    on_keys = {keys.command("pan"): command(), keys.camera("left"): small_frame(), keys.JOINTS: joint_state(),
               "no/such/key": observation()}
    good = []
    try:
        expect = {}
        for i, (key, example) in enumerate(on_keys.items()):
            bad = seeded_batch(example, N, seed=500 + i, mutations=ANY_SCHEMA_MUTATIONS)
            blast(svc, key, bad + [codec.encode(example)])
            good.append((svc.key(key), codec.encode(example)))
            expect[key] = (len(bad), 1)
        assert svc.counts_reach(expect) == expect
        params = svc.config().params
        assert params["messages"] == len(on_keys) and params["dropped"] == N * len(on_keys)
    finally:
        code = svc.stop()
    assert code == 0, svc.output()
    report = Report(out)
    assert sorted((r.key, r.payload) for r in read_messages(out, report)) == sorted(good)
    assert report.complete


def test_a_realtime_plant_that_falls_behind_still_hears_commands_and_queries(router, tmp_path):
    """At 1000 frames a second every frame is late (rendering alone takes longer): the plant
    must still apply commands and answer its config queryable, and say how late it is."""
    svc = Service(router, tmp_path, "plant", "plant", "--clock", "realtime", "--fps", "1000",
                  "--stimulus", "fixed_light")
    states = Collect(svc.bus, svc.key(keys.JOINTS), JointState)
    try:
        for _ in range(200):  # a plant this late never answered (a late frame skipped its events)
            first = svc.config()
            if first.params["late"] > 0:  # counted as it happens, not only at exit
                break
            time.sleep(0.05)  # polling a counter that is still rising
        assert first.ok and first.params["late"] > 0, first.params
        applied = first.params["applied"]
        svc.put(keys.command("tilt"), codec.encode(JointCommand(t=0.0, frame=0, joint="tilt", kind="position",
                                                                value=0.3)))
        assert states.wait(lambda s: any(abs(x.joints["tilt"].q - 0.3) < 1e-3 for x in s)), "the command never acted"
        later = svc.config()
        assert later.params["applied"] == applied + 1 and later.params["late"] > first.params["late"]
    finally:
        code = svc.stop()
    assert code == 0, svc.output()
