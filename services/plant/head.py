"""The 4-DOF head in PyBullet (DIRECT mode, own client, fixed 500 Hz step).

The servo runs once per physics tick. Each joint is driven by a PyBullet velocity
motor (torque-limited) whose target velocity the servo chooses:

- **position** command: ``v = (target − q) / time_to_next_frame`` recomputed every
  tick and clipped to the joint's speed, so a reachable target is met on the tick of
  the next camera frame (the paper's note 2: intermediate velocity control);
- **velocity** command: tracked directly, clipped to the speed limit;
- **held** (watchdog): a joint whose newest command is older than ``watchdog_s`` —
  or that has never been commanded — holds the position it had when it stopped.

Position targets are clipped to the joint range; velocities are clipped to the
speed limit and never drive a joint past its range. The motor tracks its target
velocity only as well as its torque allows, so a joint driven hard into a limit can
overshoot it by a few nanoradians in a tick: an end stop puts it back on the limit
(its outward velocity zeroed), and no reading is ever outside the range. A non-finite
command raises :class:`CommandError`. Sim time is an integer tick count, so
trajectories are bit-identical for identical command sequences.
"""

from __future__ import annotations

import functools
import math
import os
import tempfile
from dataclasses import dataclass
from typing import Literal

import numpy as np
import pybullet
from pybullet_utils import bullet_client

from escher.services.optics.kinematics import EYE_JOINT, EYES, JOINTS, LINK_TO_CAMERA, HeadConfig
from escher.services.optics.urdf import urdf

Mode = Literal["position", "velocity"]


def _clip(x: float, lo: float, hi: float) -> float:
    """``np.clip`` on one float, tie for tie: a value equal to a bound is kept, so a signed
    zero comes out as numpy's does (and ``hi`` wins if ``lo > hi``, as in numpy)."""
    x = x if x >= lo else lo
    return x if x <= hi else hi


class CommandError(ValueError):
    """A joint command that the plant refuses (unknown joint or mode, non-finite value)."""


@dataclass(frozen=True)
class JointReading:
    """One joint's state after the latest tick."""

    q: float
    qdot: float
    held: bool
    mode: str  # "position", "velocity" or "held"


@dataclass(frozen=True)
class EyePose:
    """Camera centre in world (m) and camera-to-world rotation (``d_world = rotation @ d_cam``)."""

    position: np.ndarray
    rotation: np.ndarray


@dataclass
class _Command:
    mode: Mode
    value: float
    tick: int


class Head:
    """The simulated head: commands in, joint states and eye poses out.

    ``client`` is the head's :class:`pybullet_utils.bullet_client.BulletClient`;
    stimuli that need physics (the pendulum) add their bodies to it, and
    :meth:`step_to` steps them together with the head.
    """

    def __init__(self, config: HeadConfig | None = None) -> None:
        self.config = config or HeadConfig()
        self.client = bullet_client.BulletClient(connection_mode=pybullet.DIRECT)
        c = self.client
        c.resetSimulation()
        c.setPhysicsEngineParameter(fixedTimeStep=1.0 / self.config.servo_hz, deterministicOverlappingPairs=1)
        c.setGravity(0.0, 0.0, -self.config.gravity)
        self.body = self._load()
        names = {c.getJointInfo(self.body, i)[1].decode(): i for i in range(c.getNumJoints(self.body))}
        self._index = [names[j] for j in JOINTS]
        for i in [-1, *self._index]:
            c.changeDynamics(self.body, i, linearDamping=0.0, angularDamping=0.0)
        self._forces = [self.config.limits[j].max_torque_nm for j in JOINTS]
        # The servo runs 500 times a simulated second, so its state is plain floats (lists
        # by joint), not numpy: numpy's per-call cost on four values was most of a tick.
        # The arithmetic is the same IEEE double arithmetic either way.
        self._lower = [float(self.config.limits[j].lower) for j in JOINTS]
        self._upper = [float(self.config.limits[j].upper) for j in JOINTS]
        self._vmax = [float(self.config.limits[j].max_speed) for j in JOINTS]
        # PyBullet's functions bound to this client once (the client's attribute lookup
        # wraps each call anew).
        cid = {"physicsClientId": c._client}
        self._get_states = functools.partial(pybullet.getJointStates, **cid)
        self._set_motors = functools.partial(pybullet.setJointMotorControlArray, **cid)
        self._step_simulation = functools.partial(pybullet.stepSimulation, **cid)
        self._dt = 1.0 / self.config.servo_hz
        self._ticks_per_frame = self.config.servo_hz / self.config.frame_rate_hz
        self._watchdog_ticks = int(round(self.config.watchdog_s * self.config.servo_hz))
        self._tick = 0
        self._commands: dict[str, _Command | None] = {j: None for j in JOINTS}
        self._held = [True] * len(JOINTS)
        self.reset_joints(self.config.initial_q)

    def _load(self) -> int:
        fd, path = tempfile.mkstemp(suffix=".urdf", prefix="escher_head_")
        try:
            with os.fdopen(fd, "w") as f:
                f.write(urdf(self.config))
            return self.client.loadURDF(
                path, useFixedBase=True, flags=pybullet.URDF_USE_INERTIA_FROM_FILE
            )
        finally:
            os.unlink(path)

    # ---- lifecycle -------------------------------------------------------------
    def close(self) -> None:
        """Disconnect the physics client (idempotent)."""
        if self.client is not None:
            self.client.disconnect()
            self.client = None

    def __enter__(self) -> "Head":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def reset_joints(self, q: dict[str, float]) -> None:
        """Teleport joints to ``q`` (rad, clipped to limits) at rest; they are held there."""
        for k, j in enumerate(JOINTS):
            if j in q:
                value = float(np.clip(self._finite(j, q[j]), self._lower[k], self._upper[k]))
                self.client.resetJointState(self.body, self._index[k], value, 0.0)
        self._read()
        self._hold_q = list(self._q)
        self._held = [True] * len(JOINTS)
        self._commands = {j: None for j in JOINTS}

    # ---- time -------------------------------------------------------------------
    @property
    def tick(self) -> int:
        """Number of servo ticks since start."""
        return self._tick

    @property
    def time(self) -> float:
        """Sim time in seconds (tick / servo_hz)."""
        return self._tick * self._dt

    def frame_tick(self, frame: int) -> int:
        """Servo tick on which camera frame ``frame`` is exposed."""
        return int(math.floor(frame * self._ticks_per_frame + 1e-9))

    def _ticks_to_next_frame(self) -> int:
        j = int(self._tick // self._ticks_per_frame)
        while self.frame_tick(j) <= self._tick:
            j += 1
        return self.frame_tick(j) - self._tick

    # ---- commands -----------------------------------------------------------------
    @staticmethod
    def _finite(joint: str, value: float) -> float:
        try:
            v = float(value)
        except (TypeError, ValueError) as exc:
            raise CommandError(f"command for {joint!r} must be a number, got {value!r}") from exc
        if not math.isfinite(v):
            raise CommandError(f"command for {joint!r} must be finite, got {v}")
        return v

    def command(self, joint: str, mode: Mode, value: float) -> float:
        """Set ``joint``'s command now; returns the value after clipping.

        ``mode`` "position": target angle in rad, clipped to the joint range.
        ``mode`` "velocity": rad/s, clipped to the speed limit.
        Raises :class:`CommandError` for an unknown joint or mode or a non-finite value.
        """
        if joint not in JOINTS:
            raise CommandError(f"unknown joint {joint!r}; expected one of {JOINTS}")
        v = self._finite(joint, value)
        k = JOINTS.index(joint)
        if mode == "position":
            v = float(np.clip(v, self._lower[k], self._upper[k]))
        elif mode == "velocity":
            v = float(np.clip(v, -self._vmax[k], self._vmax[k]))
        else:
            raise CommandError(f"unknown mode {mode!r} for {joint!r}; expected 'position' or 'velocity'")
        self._commands[joint] = _Command(mode, v, self._tick)
        return v

    def command_position(self, joint: str, target: float) -> float:
        """Position command (rad), reached on the next frame if the speed limit allows."""
        return self.command(joint, "position", target)

    def command_velocity(self, joint: str, velocity: float) -> float:
        """Velocity command (rad/s), tracked until the next command or the watchdog."""
        return self.command(joint, "velocity", velocity)

    # ---- the servo -----------------------------------------------------------------
    def _servo_velocities(self) -> list[float]:
        ticks_left = self._ticks_to_next_frame()
        span = ticks_left * self._dt
        dt = self._dt
        vel = []
        for k, j in enumerate(JOINTS):
            cmd = self._commands[j]
            q = self._q[k]
            held = cmd is None or self._tick - cmd.tick > self._watchdog_ticks
            if held and not self._held[k]:
                self._hold_q[k] = q
            self._held[k] = held
            if cmd is None or held:
                v = (self._hold_q[k] - q) / span
            elif cmd.mode == "position":
                v = (cmd.value - q) / span
            else:
                v = cmd.value
            vmax = self._vmax[k]
            v = _clip(v, -vmax, vmax)
            # Never drive a joint past its range within one tick.
            vel.append(_clip(v, (self._lower[k] - q) / dt, (self._upper[k] - q) / dt))
        return vel

    def _read(self) -> None:
        states = self._get_states(self.body, self._index)
        self._q = [s[0] for s in states]
        self._qdot = [s[1] for s in states]

    def step(self) -> None:
        """Advance one servo tick (1/servo_hz s) of physics."""
        vel = self._servo_velocities()
        self._set_motors(self.body, self._index, pybullet.VELOCITY_CONTROL, targetVelocities=vel,
                         forces=self._forces)
        self._step_simulation()
        self._tick += 1
        self._read()
        self._end_stops()

    def _end_stops(self) -> None:
        """Put a joint that went past its range back on the limit (an inelastic end stop)."""
        out = [k for k, q in enumerate(self._q) if q < self._lower[k] or q > self._upper[k]]
        if not out:
            return
        for k in out:
            q = _clip(self._q[k], self._lower[k], self._upper[k])
            outward = (self._qdot[k] < 0) if self._q[k] < self._lower[k] else (self._qdot[k] > 0)
            self.client.resetJointState(self.body, self._index[k], q, 0.0 if outward else float(self._qdot[k]))
        self._read()

    def step_to(self, t: float) -> None:
        """Advance physics to the last tick at or before sim time ``t`` (s)."""
        target = int(math.floor(t * self.config.servo_hz + 1e-9))
        if target < self._tick:
            raise ValueError(f"step_to({t}) is before the current sim time {self.time}")
        while self._tick < target:
            self.step()

    def step_to_frame(self, frame: int) -> None:
        """Advance physics to the tick of camera frame ``frame``."""
        self.step_to(self.frame_tick(frame) * self._dt)

    # ---- readings -------------------------------------------------------------------
    def joint_state(self) -> dict[str, JointReading]:
        """q (rad), qdot (rad/s), held flag and effective mode of every joint, by name."""
        out = {}
        for k, j in enumerate(JOINTS):
            cmd = self._commands[j]
            held = bool(cmd is None or self._tick - cmd.tick > self._watchdog_ticks)
            mode = "held" if cmd is None or held else cmd.mode
            out[j] = JointReading(float(self._q[k]), float(self._qdot[k]), held, mode)
        return out

    def positions(self) -> dict[str, float]:
        """Joint angles (rad) by name."""
        return {j: float(self._q[k]) for k, j in enumerate(JOINTS)}

    def eye_pose(self, eye: str) -> EyePose:
        """Pose of ``eye``'s camera from PyBullet's link state (agrees with :func:`kinematics.eye_pose`)."""
        if eye not in EYES:
            raise ValueError(f"unknown eye {eye!r}; expected one of {EYES}")
        link = self._index[JOINTS.index(EYE_JOINT[eye])]
        state = self.client.getLinkState(self.body, link, computeForwardKinematics=True)
        r_link = np.array(self.client.getMatrixFromQuaternion(state[5])).reshape(3, 3)
        return EyePose(np.array(state[4]), r_link @ LINK_TO_CAMERA)
