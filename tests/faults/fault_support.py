"""Helpers for the fault tests: a head stack under the launcher, a bus probe, SIGKILL by
service name, and the recording read back into per-frame series.

The stack is the experiment's (:func:`escher.services.experiment.stack.compose`: router,
lockstep plant, vision, one controller process per joint, a recorder of everything but
the images), with restart policies and short backoffs added, the controllers
checkpointing often, and every file (checkpoints, launcher state, logs, recordings)
under the test's tmp_path, on the test's own port and head name.
"""

from __future__ import annotations

import math
import os
import signal
import subprocess
import threading
import uuid
from collections import defaultdict
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest
from escher_support import free_port, poll_until

from escher.bus import ZenohBus
from escher.launch import harness
from escher.launch.state import StatePaths
from escher.node import query_config
from escher.schemas.codec import decode, decode_any
from escher.schemas.messages import (
    EYES,
    JOINTS,
    Clock,
    FelDiagnostics,
    GroundTruth,
    JointCommand,
    JointState,
    TargetObservation,
)
from escher.services.experiment.plan import ADAPTIVE, HELD, Run
from escher.services.experiment.score import (
    FOVEA_DEG,  # the scorer's acquisition criterion
)
from escher.services.experiment.stack import compose
from escher.services.plant.stimuli import Scenario, SmoothLight
from escher.services.recorder.read import Report, read_messages
from escher.spec import REGISTRY
from escher.zconf import ZenohSettings

CONTROLLERS = {joint: REGISTRY.get("fel").identity(joint) for joint in JOINTS}  # joint -> stack service name


def wait_until(condition: Callable[[], object], timeout: float, what: str, poll: float = 0.05) -> object:
    """Poll ``condition`` (a state file, a counter: things without a change event)."""
    return poll_until(condition, timeout, what, poll)


def head_run(seed: int = 1, duration_s: float = 600.0, light: SmoothLight | None = None) -> Run:
    """A smoothly moving light; pan frozen, tilt and both vergences learning (the fixation
    experiment with a learning left eye). ``duration_s`` only bounds a runaway test."""
    scenario = Scenario(name="smooth_light", seed=seed, duration_s=duration_s + 1,
                        stimulus=light or SmoothLight())
    joints = dict(zip(JOINTS, (HELD, ADAPTIVE, ADAPTIVE, ADAPTIVE), strict=True))
    return Run(name="faults", experiment="faults", scenario=scenario, duration_s=duration_s, joints=joints)


@dataclass
class HeadStack:
    """One test's head stack: its files, its launcher, a bus probe on its router."""

    root: Path
    run: Run = field(default_factory=head_run)
    checkpoint_every: float = 0.5
    backoff: float = 0.2  # the launcher's first restart delay, wall seconds
    recorder_args: str = ""
    controller_args: dict[str, str] = field(default_factory=dict)  # joint -> extra flags
    clock: str = "lockstep"
    port: int = field(default_factory=free_port)
    head: str = field(default_factory=lambda: f"t{uuid.uuid4().hex[:10]}")

    def __post_init__(self) -> None:
        self.checkpoints = self.root / "checkpoints"
        self.checkpoints.mkdir(parents=True, exist_ok=True)
        self.file = self.root / "stack.yaml"
        self.env = {**os.environ, "ESCHER_STATE_DIR": str(self.root / "state")}
        for name in ("ESCHER_CONNECT", "ESCHER_HEAD", "ESCHER_PORT", "NO_COLOR"):
            self.env.pop(name, None)
        self.endpoint = f"tcp/127.0.0.1:{self.port}"
        self.bus: ZenohBus | None = None

    # -- the stack file ---------------------------------------------------------------------
    def compose(self) -> dict:
        stack = compose(self.run, self.root, self.port, self.head, self.checkpoints)
        (self.root / "scenario.json").write_text(self.run.scenario.model_dump_json(indent=2))
        for name, body in stack["services"].items():
            body["restart"] = "on-failure"
            body.setdefault("x-escher", {}).update(backoff_seconds=self.backoff,
                                                   backoff_max_seconds=max(1.0, self.backoff), max_restarts=5)
            if name in CONTROLLERS.values():
                body["command"] += f" --checkpoint-every {self.checkpoint_every}"
                joint = next(j for j, n in CONTROLLERS.items() if n == name)
                if joint in self.controller_args:
                    body["command"] += f" {self.controller_args[joint]}"
                # INFO: the controller's log says whether it restored a checkpoint
                body["environment"] = {**body["environment"], "ESCHER_LOG_LEVEL": "INFO"}
            if name == "recorder":
                # Rotating (run_000.mcap, ...): a restarted recorder continues in the next file.
                body["command"] += f" --max-seconds 100000 {self.recorder_args}".rstrip()
        stack["services"]["plant"]["command"] = stack["services"]["plant"]["command"].replace(
            "--answer-timeout 5", f"--answer-timeout 2 --clock {self.clock}")
        return stack

    def checkpoint(self, joint: str) -> Path:
        return self.checkpoints / f"fel-{joint}.npz"

    # -- the launcher (escher.launch.harness) ---------------------------------------------------
    @property
    def launcher(self) -> harness.Stack:
        return harness.Stack(self.file, self.env)

    def escher(self, *args: str, timeout: float = 60.0) -> subprocess.CompletedProcess[str]:
        return self.launcher.escher(*args, timeout=timeout)

    def up(self) -> None:
        harness.write_stack(self.compose(), self.root)
        self.launcher.up(timeout=180)
        self.bus = ZenohBus.open(ZenohSettings(connect=[self.endpoint]))

    def down(self) -> None:
        if self.bus is not None:
            self.bus.close()
            self.bus = None
        if (self.root / "state").is_dir():
            self.launcher.down()

    def ps(self) -> dict[str, dict]:
        """``escher ps --json``: each service's state, pid and restarts."""
        return self.launcher.ps()

    def state(self) -> dict[str, dict]:
        """The launcher's state file, read directly (what ``ps`` shows, without starting a
        Python process per look: this is polled)."""
        state = StatePaths(self.root / "state" / f"escher-{self.head}").read()
        assert state is not None, "no launcher has run"
        return {name: row.model_dump() for name, row in state.services.items()}

    def controller_params(self) -> dict[str, dict]:
        """Each joint controller's config parameters (updates, restored_updates, ...)."""
        return {j: query_config(self.bus, self.head, f"fel-{j}").params for j in JOINTS}

    def log(self, service: str) -> str:
        return self.launcher.log(service)

    def logs(self) -> str:
        return self.launcher.logs()

    def kill(self, service: str) -> int:
        """SIGKILL a service's process group; returns the dead pid once it is gone."""
        pid = self.state()[service]["pid"]
        assert pid, f"{service} has no pid"
        os.killpg(pid, signal.SIGKILL)
        wait_until(lambda: not _alive(pid), 10, f"{service} (pid {pid}) to die")
        return pid

    def restarted(self, service: str, restarts: int, timeout: float = 60.0) -> dict:
        """Wait until ``service`` is healthy again after its ``restarts``-th restart."""
        return wait_until(lambda: (row := self.state()[service])["restarts"] == restarts
                          and row["state"] == "healthy" and row, timeout,
                          f"{service} to be healthy after {restarts} restart(s)")

    def recordings(self) -> list[Path]:
        return sorted(self.root.glob("run*.mcap"))


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:  # a zombie (not yet reaped by the launcher) is dead
        return Path(f"/proc/{pid}/stat").read_text().split(")")[-1].split()[0] != "Z"
    except OSError:
        return False


class Probe:
    """A test-side subscriber: the newest frame, and events on the messages that matter."""

    def __init__(self, bus: ZenohBus, head: str) -> None:
        self.head = head
        self.frame = -1
        self.commands: dict[str, list[int]] = defaultdict(list)  # joint -> frames answered
        self.observations: dict[str, list[int]] = defaultdict(list)
        self._cond = threading.Condition()
        self._handles = [
            bus.subscribe(f"escher/{head}/clock", self._on_clock),
            bus.subscribe(f"escher/{head}/joint/*/command", self._on_command),
            bus.subscribe(f"escher/{head}/vision/*/target", self._on_observation),
        ]

    def _on_clock(self, key: str, payload: bytes) -> None:
        clock = decode(payload, Clock)
        with self._cond:
            self.frame = max(self.frame, clock.frame)
            self._cond.notify_all()

    def _on_command(self, key: str, payload: bytes) -> None:
        cmd = decode(payload, JointCommand)
        with self._cond:
            self.commands[cmd.joint].append(cmd.frame)
            self._cond.notify_all()

    def _on_observation(self, key: str, payload: bytes) -> None:
        obs = decode(payload, TargetObservation)
        with self._cond:
            self.observations[obs.eye].append(obs.frame)
            self._cond.notify_all()

    def wait(self, condition: Callable[[Probe], bool], timeout: float, what: str) -> None:
        with self._cond:
            if not self._cond.wait_for(lambda: condition(self), timeout):
                pytest.fail(f"timed out after {timeout} s waiting for {what} (frame {self.frame})")

    def wait_frame(self, frame: int, timeout: float = 120.0) -> None:
        self.wait(lambda p: p.frame >= frame, timeout, f"frame {frame}")

    def close(self) -> None:
        for handle in self._handles:
            handle.undeclare()


# ----------------------------------------------------------------------------- recordings


@dataclass
class Series:
    """A run's per-frame series from its recording(s); index = frame, NaN where absent."""

    frames: int
    t: np.ndarray
    truth: np.ndarray  # bool: ground truth recorded for the frame
    vertical: dict[str, np.ndarray]  # true vertical angle of the target per eye, deg
    ecc: dict[str, np.ndarray]  # true eccentricity per eye, deg
    q: dict[str, np.ndarray]  # joint angles from JointState, rad
    held: dict[str, np.ndarray]  # bool: the plant's watchdog held the joint
    commanded: dict[str, np.ndarray]  # bool: a command for the joint answered the frame
    weight_norm: dict[str, np.ndarray]
    dominance: dict[str, np.ndarray]
    observed: dict[str, np.ndarray]  # bool: vision answered the frame for the eye
    reports: list[Report] = field(default_factory=list)  # what reading each file found


def load_series(paths: list[Path]) -> Series:
    messages = []
    reports = []
    for path in paths:
        report = Report(path)
        messages += [decode_any(rec.payload) for rec in read_messages(path, report)]
        reports.append(report)
    n = 1 + max((m.frame for m in messages if isinstance(m, (GroundTruth, JointState))), default=-1)

    def nan() -> np.ndarray:
        return np.full(n, np.nan)

    def false() -> np.ndarray:
        return np.zeros(n, bool)

    s = Series(frames=n, t=np.arange(n) / 30.0, truth=false(), vertical={e: nan() for e in EYES},
               ecc={e: nan() for e in EYES}, q={j: nan() for j in JOINTS}, held={j: false() for j in JOINTS},
               commanded={j: false() for j in JOINTS}, weight_norm={j: nan() for j in JOINTS},
               dominance={j: nan() for j in JOINTS}, observed={e: false() for e in EYES}, reports=reports)
    for m in messages:
        if not hasattr(m, "frame") or m.frame >= n:
            continue
        k = m.frame
        if isinstance(m, GroundTruth):
            s.truth[k] = True
            for eye, tr in m.eyes.items():
                s.vertical[eye][k] = math.degrees(tr.vertical)
                s.ecc[eye][k] = math.degrees(tr.eccentricity)
        elif isinstance(m, JointState):
            for j, r in m.joints.items():
                s.q[j][k] = r.q
                s.held[j][k] = r.held
        elif isinstance(m, JointCommand):
            s.commanded[m.joint][k] = True
        elif isinstance(m, FelDiagnostics):
            s.weight_norm[m.joint][k] = m.weight_norm
            s.dominance[m.joint][k] = m.dominance
        elif isinstance(m, TargetObservation):
            s.observed[m.eye][k] = True
    return s


@dataclass(frozen=True)
class Recovery:
    """How an error came back after a fault, counted from the first command back."""

    level: float  # the pre-fault level: the worst error of the 5 s before the fault, deg
    peak: float  # the worst error from the fault on, deg
    reacquired: int | None  # frames until the error is inside the fovea and stays for 1 s
    recovered: int | None  # frames until it is back under the pre-fault level and stays for 1 s

    @staticmethod
    def seconds(frames: int | None) -> float:
        return math.inf if frames is None else frames / 30.0

    @property
    def reacquired_s(self) -> float:
        return self.seconds(self.reacquired)

    @property
    def recovered_s(self) -> float:
        return self.seconds(self.recovered)


def _settles(error: np.ndarray, start: int, end: int, bound: float, stay: int) -> int | None:
    for k in range(start, end - stay + 1):
        window = error[k:k + stay]
        if not np.all(np.isnan(window)) and np.all(np.isnan(window) | (window <= bound)):
            return k - start
    return None


def recovery(error: np.ndarray, fault: int, back: int, end: int, before: int = 150,
             stay: int = 30) -> Recovery:
    """``error`` (deg, per frame) after a fault over frames ``fault``..``back`` (``back``: the
    first frame answered again), up to frame ``end``."""
    level = float(np.nanmax(error[max(0, fault - before):fault]))
    return Recovery(level, float(np.nanmax(error[fault:end])),
                    _settles(error, back, end, FOVEA_DEG, stay), _settles(error, back, end, level, stay))


def outages(answered: np.ndarray) -> list[tuple[int, int]]:
    """(first frame unanswered, first frame answered again) for each gap in a joint's commands."""
    frames = np.flatnonzero(answered)
    return [(int(frames[i]) + 1, int(frames[i + 1])) for i in np.flatnonzero(np.diff(frames) > 1)]


class Tape:
    """Every payload the recorder is asked to record, as the test hears it (the reference
    a recording is checked against)."""

    def __init__(self, bus: ZenohBus, head: str) -> None:
        from escher.services.experiment.stack import RECORDED

        self.items: list[tuple[str, bytes]] = []
        self._lock = threading.Lock()
        self._handles = [bus.subscribe(f"escher/{head}/{k}", self._on) for k in RECORDED]

    def _on(self, key: str, payload: bytes) -> None:
        with self._lock:
            self.items.append((key, payload))

    def snapshot(self) -> list[tuple[str, bytes]]:
        with self._lock:
            return list(self.items)

    def close(self) -> None:
        for handle in self._handles:
            handle.undeclare()


def per_key(items: list[tuple[str, bytes]]) -> dict[str, list[bytes]]:
    out: dict[str, list[bytes]] = defaultdict(list)
    for key, payload in items:
        out[key].append(payload)
    return out
