"""One joint's feedback-error-learning controller (Kawato), without any transport.

Each frame the controller gets its joint's visual signal (pixels) and its own encoder
reading, and answers with a command ``u = u_fb + u_nn``:

- ``u_fb = K · s``: the conventional feedback controller, a crude low-gain linear map
  of the joint's visual signal ``s``. Its only innate knowledge is the direction that
  reduces the error (``sign``); its gain is far below what the lens needs in the
  periphery.
- ``u_nn``: the neural inverse model (:mod:`.network`), fed with the desired motion
  (the target's image error and its own image motion, both components), the joint's
  proprioception (angle, velocity) and an efference copy of its last two commands,
  still in flight under the loop delay (the controller knows what it sent; no model).

Learning, every frame: ``u_fb`` of frame k is the error of the network output that
produced what frame k shows, which is the output of frame ``k - delay_frames`` (with a
50 ms delay at 30 Hz, a command is realised two frames after its image). The weights
move along ``u_fb(k) · ∂u_nn(k−d)/∂w`` with momentum and weight decay.

Position control (§3.3, from the centroid's displacement): the command is an angle,
``q(k) + u`` (the joint's angle when the image was taken, plus a displacement).
Velocity control (from the target's self-motion-corrected flow): the command is a rate,
``u`` rad/s, where the reflex maps the target's image velocity, plus a weak position
term that keeps the target from drifting off.

When nothing has been seen for ``recentre_after_frames`` frames (2 s by default), the
joint drifts back towards its rest angle: an innate looking-around that lets a head
whose target left the field (or that turned to a limit) find it again.

Modes: ``held`` (frozen), ``linear`` (reflex only: the paper's reference eye),
``adaptive`` (reflex + network, learning), ``fixed`` (reflex + network, no learning),
``playback`` (a memory prototype plays through the joint; learning is gated).
"""

from __future__ import annotations

import json
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from escher.atomic import atomic_writer
from escher.schemas.messages import JOINTS, MAX_PLAYBACK_FRAMES, Prototype

from .network import Network

Mode = Literal["held", "linear", "adaptive", "fixed", "playback"]
MODES: tuple[str, ...] = ("held", "linear", "adaptive", "fixed", "playback")
Control = Literal["position", "velocity"]

# Settable at run time through the config queryable; the rest is fixed at start.
SETTABLE = ("gain", "velocity_gain", "velocity_position_gain", "learning_rate", "momentum",
            "weight_decay", "delay_frames", "dominance_smoothing", "recentre_after_frames", "recentre_rate")


class FelParams(BaseModel):
    """A controller's parameters (defaults: see docs/ARCHITECTURE.md, "Controllers")."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    joint: Literal["pan", "tilt", "vergence_left", "vergence_right"]
    control: Control = "position"
    sign: float = Field(-1.0, description="innate direction: which way reduces the error")
    gain: float = Field(3e-4, ge=0, le=1, description="reflex gain, rad per px (position)")
    velocity_gain: float = Field(3e-4, ge=0, le=1, description="reflex, rad/s per px/s (velocity)")
    velocity_position_gain: float = Field(4.5e-3, ge=0, le=1, description="reflex, rad/s per px (velocity)")
    hidden: int = Field(12, ge=1, le=256)
    learning_rate: float = Field(0.02, ge=0, le=10)
    momentum: float = Field(0.8, ge=0, lt=1)
    weight_decay: float = Field(1e-5, ge=0, le=1)
    delay_frames: int = Field(2, ge=0, le=30, description="frames between a command and its effect")
    dominance_smoothing: float = Field(0.05, gt=0, le=1, description="EMA factor of the reported dominance")
    recentre_after_frames: int = Field(
        60, ge=0, description="target unseen this long: drift back towards rest (0 = never)")
    recentre_rate: float = Field(0.05, ge=0, le=1, description="share of the way back to rest per frame")
    efference_copy: bool = Field(True, description="feed the network the last two commands sent")
    seed: int = 0


@dataclass(frozen=True)
class JointInput:
    """What one frame tells a joint's controller (all in pixels and encoder units)."""

    frame: int
    t: float
    seen: bool
    error: tuple[float, float] = (0.0, 0.0)  # target minus image centre, px (x right, y down)
    flow: tuple[float, float] = (0.0, 0.0)  # target's own image velocity, px/s
    q: float = 0.0
    qdot: float = 0.0
    horizontal: bool = True  # which error component is this joint's signal


@dataclass(frozen=True)
class Step:
    """The controller's answer to one frame."""

    frame: int
    kind: Literal["position", "velocity", "hold"]
    value: float
    signal: float
    u_fb: float
    u_nn: float
    dominance: float
    learned: bool


@dataclass
class _Playback:
    prototype: Prototype
    resume: str


class FelController:
    """Reflex plus a network that learns, on line, from the reflex's output."""

    def __init__(self, params: FelParams, mode: str = "adaptive") -> None:
        if params.joint not in JOINTS:
            raise ValueError(f"unknown joint {params.joint!r}")
        self.params = params
        self.mode: str = self._check_mode(mode)
        rng = np.random.default_rng(params.seed)
        out_scale = 0.5 if params.control == "position" else 5.0
        in_scale = np.array([240.0, 240.0, 2000.0, 2000.0, 1.0, 5.0, out_scale, out_scale])
        self.net = Network(in_scale, out_scale, params.hidden, rng)
        self._history: deque[tuple[int, tuple | None]] = deque(maxlen=32)
        self._sent: deque[float] = deque([0.0, 0.0], maxlen=2)  # efference copy, newest first
        self._playback: _Playback | None = None
        self._schedule: list[tuple[int, str]] = []
        self._unseen = 0
        self.dominance = 0.0
        self.frames = 0

    @staticmethod
    def _check_mode(mode: str) -> str:
        if mode not in MODES:
            raise ValueError(f"unknown mode {mode!r}; expected one of {list(MODES)}")
        return mode

    # ---- configuration --------------------------------------------------------------
    def set_mode(self, mode: str) -> None:
        self.mode = self._check_mode(mode)
        if mode != "playback":
            self._playback = None

    def schedule(self, changes: list[tuple[int, str]]) -> None:
        """Switch to ``mode`` when frame ``frame`` comes (deterministic in lockstep, unlike a
        query sent at some wall time): e.g. hold pan until the vergences have learned."""
        for _, mode in changes:
            self._check_mode(mode)
        self._schedule = sorted(changes)

    def update_params(self, updates: dict[str, object]) -> None:
        """Change settable parameters (validated together; nothing changes on error)."""
        fixed = sorted(set(updates) - set(SETTABLE))
        if fixed:
            raise ValueError(f"parameters {fixed} cannot change at run time; settable: {list(SETTABLE)}")
        self.params = FelParams.model_validate({**self.params.model_dump(), **updates})

    def config(self) -> dict[str, float | int | bool | str]:
        p = self.params
        values: dict[str, float | int | bool | str] = {k: getattr(p, k) for k in SETTABLE}
        values.update(control=p.control, hidden=p.hidden, updates=self.net.updates,
                      weight_norm=self.net.weight_norm(), dominance=self.dominance)
        return values

    # ---- the step ---------------------------------------------------------------------
    def _features(self, x: JointInput) -> np.ndarray:
        sent = (self._sent[0], self._sent[1]) if self.params.efference_copy else (0.0, 0.0)
        return np.array([x.error[0], x.error[1], x.flow[0], x.flow[1], x.q, x.qdot, *sent])

    def reflex(self, x: JointInput) -> tuple[float, float]:
        """(signal, u_fb): the joint's visual signal and the reflex command for it."""
        p = self.params
        axis = 0 if x.horizontal else 1
        s = x.error[axis]
        if p.control == "position":
            return s, p.sign * p.gain * s
        v = x.flow[axis]
        return v, p.sign * (p.velocity_gain * v + p.velocity_position_gain * s)

    def play(self, prototype: Prototype) -> None:
        """Play a memory prototype from its frame on, then resume the current mode."""
        if prototype.joint != self.params.joint:
            raise ValueError(f"prototype for {prototype.joint}, this controller drives {self.params.joint}")
        newest = self._history[-1][0] if self._history else None
        if newest is not None and prototype.frame - newest > MAX_PLAYBACK_FRAMES:
            # Waiting that long would hold whatever plays now: a prototype starts soon or never.
            raise ValueError(f"prototype starts at frame {prototype.frame}, {prototype.frame - newest} "
                             f"frames after this controller's newest; at most {MAX_PLAYBACK_FRAMES}")
        resume = self._playback.resume if self._playback else self.mode
        self._playback = _Playback(prototype, resume)
        self.mode = "playback"

    def _playback_step(self, x: JointInput) -> Step | None:
        pb = self._playback
        if pb is None:
            return None
        proto = pb.prototype
        index = (x.frame - proto.frame) // proto.frames_per_sample
        if index < 0:
            return None
        if index >= len(proto.values):
            self._playback, self.mode = None, pb.resume
            return None
        value = proto.values[index]
        u = value - x.q if proto.kind == "position" else value
        return Step(x.frame, proto.kind, value, 0.0, 0.0, u, 1.0, False)

    def step(self, x: JointInput) -> Step:
        """Answer frame ``x.frame``; learn from it if adaptive and the target is seen."""
        self.frames += 1
        while self._schedule and x.frame >= self._schedule[0][0]:
            self.set_mode(self._schedule.pop(0)[1])
        if self.mode == "playback":
            played = self._playback_step(x)
            if played is not None:
                self._remember(x.frame, None, played.u_nn)
                return played
        self._unseen = 0 if x.seen else self._unseen + 1
        if self.mode == "held" or not x.seen:
            self._remember(x.frame, None, 0.0)
            p = self.params
            if self.mode != "held" and p.recentre_after_frames and self._unseen > p.recentre_after_frames:
                # Nothing seen for a while: an innate drift back towards rest, so a head
                # that lost its target (or turned to a limit) looks around again.
                target = x.q * (1.0 - p.recentre_rate)
                return Step(x.frame, "position", target, 0.0, 0.0, 0.0, self.dominance, False)
            return Step(x.frame, "hold", 0.0, 0.0, 0.0, 0.0, self.dominance, False)
        signal, u_fb = self.reflex(x)
        u_nn, cache = (0.0, None)
        if self.mode in ("adaptive", "fixed"):
            u_nn, cache = self.net.forward(self._features(x))
        learned = False
        if self.mode == "adaptive":
            learned = self._learn(x.frame, u_fb)
        u = u_fb + u_nn
        share = abs(u_nn) / (abs(u_fb) + abs(u_nn)) if (u_fb or u_nn) else 0.0
        a = self.params.dominance_smoothing
        self.dominance = (1 - a) * self.dominance + a * share
        self._remember(x.frame, cache, u)
        if self.params.control == "position":
            return Step(x.frame, "position", x.q + u, signal, u_fb, u_nn, self.dominance, learned)
        return Step(x.frame, "velocity", u, signal, u_fb, u_nn, self.dominance, learned)

    def _learn(self, frame: int, u_fb: float) -> bool:
        """Credit ``u_fb`` to the network output of ``delay_frames`` frames ago."""
        target = frame - self.params.delay_frames
        for past_frame, cache in self._history:
            if past_frame == target:
                if cache is None:
                    return False
                p = self.params
                self.net.learn(cache, u_fb, p.learning_rate, p.momentum, p.weight_decay)
                return True
        return False

    def _remember(self, frame: int, cache: tuple | None, u: float) -> None:
        self._history.append((frame, cache))
        self._sent.appendleft(u)

    # ---- checkpoints ------------------------------------------------------------------
    def save(self, path: Path) -> None:
        """Write weights, momentum and settings atomically (a crash never leaves half a file)."""
        meta = {"params": self.params.model_dump(), "mode": self.mode, "dominance": self.dominance}
        with atomic_writer(Path(path)) as f:
            np.savez(f, meta=np.array(json.dumps(meta)), **self.net.state())

    def restore(self, path: Path) -> None:
        """Load a checkpoint written by :meth:`save` for the same joint and network shape."""
        with np.load(Path(path), allow_pickle=False) as data:
            state = {k: data[k] for k in data.files}
        meta = json.loads(str(state.pop("meta")))
        saved = FelParams.model_validate(meta["params"])
        if saved.joint != self.params.joint or saved.control != self.params.control:
            raise ValueError(
                f"checkpoint is for {saved.joint}/{saved.control}, "
                f"this controller is {self.params.joint}/{self.params.control}"
            )
        self.net.load(state)
        self.params = saved.model_copy(update={"seed": self.params.seed})
        self.mode = self._check_mode(meta["mode"]) if meta["mode"] != "playback" else "adaptive"
        self.dominance = float(meta["dominance"])
