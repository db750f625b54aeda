"""The ESCHeR head as a Gymnasium environment: each step is one lockstep frame of the real
plant and vision services.

``gymnasium.make("escher/Head-v0", max_frames=300, seed=...)`` starts, at each ``reset``, a
stack of the router, the plant (lockstep, waiting for four participants) and vision, on
a free port and a head name of its own. The environment is the four participants: it
declares each joint's lockstep token, and ``step(action)`` answers the current frame with
the four joints' position commands, then waits for the next frame's joint state and both
eyes' target observations. Nothing else drives the head.

- **observation** (14 floats): each eye's target error (x, y) in units of half the image
  (±1 at the frame's edge), whether each eye sees the target (0/1), the four joint angles
  (rad) and rates (rad/s), in the order of :data:`~escher.schemas.messages.JOINTS`;
- **action** (4 floats): each joint's position step from where it is, rad, within ±``max_step``;
- **reward**: ``reward(observation)``, by default minus the mean of the seeing eyes' error
  radius (half-images), −1 when neither eye sees the target;
- **truncated** after ``max_frames`` frames (never terminated: the task has no end).

A reset with a seed restarts the stack on the scenario with that seed, so the same seed
and actions give the same observations (lockstep makes the simulation deterministic).
``close`` stops the stack; so does interpreter exit.
"""

from __future__ import annotations

import atexit
import math
import os
import tempfile
import threading
import uuid
from collections.abc import Callable
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from escher.bus import ZenohBus
from escher.launch import harness
from escher.lockstep import participant_key
from escher.schemas import codec, keys
from escher.schemas.messages import EYES, JOINTS, JointCommand, JointState, TargetObservation
from escher.services.plant.stimuli import Scenario, SmoothLight
from escher.zconf import ZenohSettings

HALF_IMAGE_PX = 240.0  # ESCHeR's 480 px frame: the error's unit
Reward = Callable[[np.ndarray], float]


def gaze_reward(observation: np.ndarray) -> float:
    """Minus the mean error radius of the eyes that see the target; −1 if none does."""
    radii = [math.hypot(observation[2 * i], observation[2 * i + 1]) for i in range(2) if observation[4 + i] > 0.5]
    return -float(np.mean(radii)) if radii else -1.0


class HeadEnv(gym.Env[np.ndarray, np.ndarray]):
    metadata = {"render_modes": []}

    def __init__(self, max_frames: int = 300, max_step: float = 0.05, scenario: Scenario | None = None,
                 reward: Reward = gaze_reward, step_timeout: float = 60.0) -> None:
        self.max_frames = int(max_frames)
        self.max_step = float(max_step)
        self.scenario = scenario or Scenario(name="smooth_light", stimulus=SmoothLight())
        self.reward_fn = reward
        self.step_timeout = step_timeout
        self._low = np.array([-2.0] * 4 + [0.0] * 2 + [-math.pi] * 4 + [-100.0] * 4, dtype=np.float32)
        self._high = np.array([2.0] * 4 + [1.0] * 2 + [math.pi] * 4 + [100.0] * 4, dtype=np.float32)
        self.observation_space = gym.spaces.Box(low=self._low, high=self._high)
        self.action_space = gym.spaces.Box(-self.max_step, self.max_step, shape=(len(JOINTS),), dtype=np.float32)
        self._folder = Path(tempfile.mkdtemp(prefix="escher-gym-"))
        self._stack: harness.Stack | None = None
        self._bus: ZenohBus | None = None
        self._handles: list[Any] = []
        self._parts: dict[int, dict[str, Any]] = {}
        self._cond = threading.Condition()
        self._frame = 0
        self._state: JointState | None = None
        atexit.register(self.close)

    # -- the stack ----------------------------------------------------------------------------
    def _start(self, seed: int) -> None:
        self._stop()
        port, head = harness.free_port(), f"gym{uuid.uuid4().hex[:8]}"
        endpoint = f"tcp/127.0.0.1:{port}"
        run = self._folder / f"seed{seed}"
        run.mkdir(parents=True, exist_ok=True)
        scenario = self.scenario.model_copy(update={"seed": seed,
                                                    "duration_s": (self.max_frames + 10) / 30.0})
        (run / "scenario.json").write_text(scenario.model_dump_json())
        env = {"ESCHER_CONNECT": endpoint, "ESCHER_HEAD": head, "ESCHER_LOG_LEVEL": "WARNING"}
        healthy = {"router": {"condition": "service_healthy"}}
        stack = {"name": f"escher-{head}", "x-escher": {"connect": [endpoint]}, "services": {
            "router": {"command": f"escher router --listen {endpoint} --head {head}",
                       "environment": {"ESCHER_LOG_LEVEL": "WARNING"}},
            "vision": {"command": "escher run vision", "environment": env, "depends_on": healthy},
            "plant": {"command": f"escher run plant --scenario {run / 'scenario.json'} --participants 4"
                                 f" --frames {self.max_frames + 2} --answer-timeout {self.step_timeout}"
                                 f" --startup-timeout {self.step_timeout}",
                      "environment": env, "depends_on": {**healthy, "vision": {"condition": "service_healthy"}}},
        }}
        launcher_env = {**os.environ, "ESCHER_STATE_DIR": str(run / "state")}
        self._stack = harness.Stack(harness.write_stack(stack, run), launcher_env)
        self._stack.up()
        self._bus = ZenohBus.open(ZenohSettings(connect=[endpoint]))
        prefix = keys.head_prefix(head)
        self._prefix = prefix
        self._handles = [
            self._bus.subscribe(f"{prefix}/{keys.JOINTS}", self._on_state),
            self._bus.subscribe(f"{prefix}/vision/*/target", self._on_target),
        ]
        self._handles += [self._bus.token(f"{prefix}/{participant_key(j, f'gym-{j}')}") for j in JOINTS]

    def _stop(self) -> None:
        for handle in reversed(self._handles):
            handle.undeclare()
        self._handles = []
        if self._bus is not None:
            self._bus.close()
            self._bus = None
        if self._stack is not None:
            self._stack.down()
            self._stack = None
        with self._cond:
            self._parts.clear()

    # -- frames -------------------------------------------------------------------------------
    def _add(self, frame: int, part: str, message: Any) -> None:
        with self._cond:
            self._parts.setdefault(frame, {})[part] = message
            self._cond.notify_all()

    def _on_state(self, key: str, payload: bytes) -> None:
        state = codec.decode(payload, JointState)
        self._add(state.frame, "state", state)

    def _on_target(self, key: str, payload: bytes) -> None:
        obs = codec.decode(payload, TargetObservation)
        self._add(obs.frame, obs.eye, obs)

    def _observe(self, frame: int) -> np.ndarray:
        """Wait for ``frame``'s joint state and both eyes' observations."""
        with self._cond:
            if not self._cond.wait_for(lambda: len(self._parts.get(frame, {})) == 3, self.step_timeout):
                raise RuntimeError(f"frame {frame} did not come within {self.step_timeout} s")
            parts = self._parts.pop(frame)
            for old in [f for f in self._parts if f < frame]:
                del self._parts[old]
        state = parts["state"]
        self._state = state
        eyes = [parts[e] for e in EYES]
        errors = [v / HALF_IMAGE_PX for o in eyes for v in (o.error if o.seen else (0.0, 0.0))]
        seen = [1.0 if o.seen else 0.0 for o in eyes]
        q = [state.joints[j].q for j in JOINTS]
        qdot = [state.joints[j].qdot for j in JOINTS]
        values = np.array([*errors, *seen, *q, *qdot], dtype=np.float32)
        return np.clip(values, self._low, self._high)

    # -- the Gymnasium API --------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        chosen = int(self.np_random.integers(0, 2**31 - 1)) if seed is None else int(seed)
        self._start(chosen)
        self._frame = 0
        return self._observe(0), {"frame": 0, "seed": chosen}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if self._bus is None or self._state is None:
            raise RuntimeError("call reset() before step()")
        steps = np.clip(np.asarray(action, dtype=np.float64), -self.max_step, self.max_step)
        for joint, delta in zip(JOINTS, steps, strict=True):
            q = self._state.joints[joint].q
            command = JointCommand(t=self._state.t, frame=self._frame, joint=joint, kind="position",
                                   value=float(q + delta), u_fb=float(delta), mode="linear")
            self._bus.put(f"{self._prefix}/{keys.command(joint)}", codec.encode(command))
        self._frame += 1
        observation = self._observe(self._frame)
        truncated = self._frame >= self.max_frames
        return observation, self.reward_fn(observation), False, truncated, {"frame": self._frame}

    def close(self) -> None:
        self._stop()
