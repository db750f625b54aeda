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

Two inverse models (``learner``): ``paper``, the paper's three-layer arctan network
above, and ``radial`` (:mod:`.radial`), a population code of the image error whose
output is zero at zero error, credited only once the joint has reached the command
being judged (no efference copy in its input). Both learn from the reflex alone. With
the radial learner, pan (the redundant joint) follows the target's own image motion with
the velocity reflex (``flow_reflex``: its share of the gaze) and its learned gain never
outdoes its reflex (``learned_gain_max``): the eyes are the fast loop.

Modes: ``held`` (frozen), ``linear`` (reflex only: the paper's reference eye),
``adaptive`` (reflex + network, learning), ``fixed`` (reflex + network, no learning),
``playback`` (a memory prototype plays through the joint in the network's place, the
reflex under it unless ``playback_reflex`` is off; learning is gated). A
prototype waits for its frame while the joint goes on as it was (it is dropped if the
target reappears first), and from its second frame yields to tracking when the target
reappears after a blank or the joint's image error exceeds the prototype's
``yield_px``: the motion in view is not the one played.
"""

from __future__ import annotations

import json
import math
import os
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar, Literal, cast

import numpy as np
from pydantic import ConfigDict, Field, model_validator

from escher.atomic import atomic_writer
from escher.errors import EscherError
from escher.params import Params, check_mode, updated
from escher.schemas.messages import JOINTS, MAX_PLAYBACK_FRAMES, ControllerMode, Prototype

from .network import Network
from .radial import RadialLearner

Mode = Literal["held", "linear", "adaptive", "fixed", "playback"]
MODES: tuple[ControllerMode, ...] = ("held", "linear", "adaptive", "fixed", "playback")
Control = Literal["position", "velocity"]
Learner = Literal["paper", "radial"]
LEARNERS: tuple[str, ...] = ("paper", "radial")

# Settable at run time through the config queryable; the rest is fixed at start.
SETTABLE = ("gain", "velocity_gain", "velocity_position_gain", "learning_rate", "momentum",
            "weight_decay", "delay_frames", "dominance_smoothing", "recentre_after_frames", "recentre_rate")

OUT_SCALE = {"position": 0.5, "velocity": 5.0}  # the network's output scale, rad or rad/s
# The learning loop's step: rate x reflex gain / (output scale x (1 - momentum)), the
# weight change per pixel of error under a steady error. On the toy eye every setting up
# to 1.2e-4 learned and every one from 1.8e-4 up diverged, whichever of rate, gain or
# momentum made it (the defaults: 6e-5 in position, 9e-5 in velocity).
MAX_LEARNING_STEP = 1.2e-4
# |u_nn| beyond this many output scales (5 rad, 50 rad/s) is a diverged network.
DIVERGED_OUTPUT = 10.0
GOOD_EVERY = 30  # learning updates between snapshots of known-good weights
SAME_READING = 1e-9  # rad: two encoder readings this close are one (a joint at rest reads the same)


def _mode(mode: str) -> ControllerMode:
    """``mode`` if it is one of the controller's (:class:`FelParams`' ``modes``)."""
    return cast(ControllerMode, check_mode(FelParams, mode, "the controller"))


class CheckpointError(EscherError, ValueError):
    """A checkpoint cannot be used or written (unreadable, not finite, another controller's)."""


class FelParams(Params):
    """A controller's parameters (defaults: see docs/ARCHITECTURE.md, "Controllers"), its
    modes and the fields settable at run time (checked only here, :func:`check_mode`).

    Strict: a run-time ``--set`` of ``"0.5"`` or ``true`` for a number is refused."""

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)
    modes: ClassVar[tuple[str, ...]] = MODES
    settable: ClassVar[tuple[str, ...]] = SETTABLE

    joint: Literal["pan", "tilt", "vergence_left", "vergence_right"]
    control: Control = "position"
    sign: float = Field(-1.0, description="innate direction: which way reduces the error")
    gain: float = Field(3e-4, ge=0, le=1, description="reflex gain, rad per px (position)")
    velocity_gain: float = Field(3e-4, ge=0, le=1, description="reflex, rad/s per px/s (velocity)")
    velocity_position_gain: float = Field(4.5e-3, ge=0, le=1, description="reflex, rad/s per px (velocity)")
    hidden: int = Field(12, ge=1, le=256, description="hidden units of the paper's network")
    learning_rate: float = Field(0.02, ge=0, le=10, description="the network's learning rate")
    momentum: float = Field(0.8, ge=0, lt=1)
    weight_decay: float = Field(
        1e-4, ge=0, le=0.1,
        description="share of every weight removed per learning update, outside the momentum term "
                    "(1e-4: an unsupported weight halves in about 7000 updates, 4 min of learning)")
    delay_frames: int = Field(2, ge=0, le=30, description="frames between a command and its effect")
    dominance_smoothing: float = Field(0.05, gt=0, le=1, description="EMA factor of the reported dominance")
    recentre_after_frames: int = Field(
        60, ge=0, description="target unseen this long: drift back towards rest (0 = never)")
    recentre_rate: float = Field(0.05, ge=0, le=1, description="share of the way back to rest per frame")
    efference_copy: bool = Field(True, description="feed the network the last two commands sent")
    learner: Learner = Field(
        "paper", description="the inverse model: the paper's arctan network (paper) or a population "
                             "code of the image error with completion-gated credit (radial)")
    radial_rate: float = Field(0.3, gt=0, le=20, description="radial: share of u_fb moved per update, settled")
    radial_first_rate: float = Field(
        2.0, gt=0, le=20, description="radial: the same for a region of the image not yet credited (it "
                                      "settles to radial_rate over about 20 credits)")
    radial_predict: bool | None = Field(
        None, description="radial: lead a moving target by its motion, estimated from the joint's own "
                          "signals (encoder plus learned displacement) over the last frames; default on, "
                          "except for pan, whose own estimate would count the eyes' share as the target's")
    null_damping: float | None = Field(
        None, ge=0, le=0.25,
        description="radial: share of the joint's own period-2 motion (its encoder's second difference) "
                    "taken out of each command; default 0.25 for pan, whose vibration against the eyes "
                    "no image error shows, 0 for the others")
    flow_reflex: bool | None = Field(
        None, description="radial: follow the target's own image motion (its self-motion-corrected flow) with "
                          "the velocity reflex velocity_gain, innate and not learned; default on for pan, whose "
                          "share of the gaze it is (the eyes' lead already counts pan's motion), off for the others")
    learned_gain_max: float | None = Field(
        None, ge=0, description="radial: the learned gain never goes above this many reflex gains; default 0 "
                                "for pan (its error loop is never faster than its reflex: the eyes are the fast "
                                "loop), none for the others")
    predict_window: int = Field(5, ge=2, le=30, description="radial: frame-to-frame motions the estimate fits")
    completion_tol_deg: float = Field(
        0.25, gt=0, le=10, description="radial: credit a command only once the joint is this close to it")
    radial_credit_once: bool = Field(
        False, description="radial: credit one output per encoder reading: the output of the frame after a "
                           "credited one, made from the same reading (before the first command could act: a "
                           "release, a flash's onset), judges the same error again and is not credited. Off "
                           "by default until the committed report is made with it (docs/robustness)")
    playback_reflex: bool = Field(
        True, description="the reflex stays on under a memory prototype: the prototype stands for the learned "
                          "part of the command (u_nn), the reflex still corrects what the image shows; "
                          "learning stays gated (off: the prototype alone drives the joint)")
    seed: int = 0

    def learning_step(self) -> float:
        """Weight change per pixel of steady error (see :data:`MAX_LEARNING_STEP`)."""
        gain = self.gain if self.control == "position" else self.velocity_position_gain
        return self.learning_rate * gain / (OUT_SCALE[self.control] * (1.0 - self.momentum))

    @model_validator(mode="after")
    def _joint_defaults(self) -> "FelParams":
        # Resolved here, so a dump (a checkpoint's settings) holds the values in force.
        if self.radial_predict is None:
            object.__setattr__(self, "radial_predict", self.joint != "pan")
        radial_pan = self.joint == "pan" and self.learner == "radial"
        if self.null_damping is None:
            object.__setattr__(self, "null_damping", 0.25 if radial_pan else 0.0)
        if self.flow_reflex is None:
            object.__setattr__(self, "flow_reflex", radial_pan)
        if self.learned_gain_max is None and radial_pan:
            object.__setattr__(self, "learned_gain_max", 0.0)
        return self

    @model_validator(mode="after")
    def _radial_is_position_only(self) -> "FelParams":
        if self.learner == "radial" and self.control != "position":
            raise ValueError("the radial learner drives position commands only; use learner 'paper' "
                             "for velocity control")
        if self.learner != "radial" and (self.flow_reflex or self.learned_gain_max is not None):
            raise ValueError("flow_reflex and learned_gain_max belong to the radial learner; the paper's "
                             "network has neither")
        return self

    @model_validator(mode="after")
    def _learning_converges(self) -> "FelParams":
        step = self.learning_step()
        if step > MAX_LEARNING_STEP * (1 + 1e-9):  # the bound itself passes, rounding aside
            gain = "gain" if self.control == "position" else "velocity_position_gain"
            raise ValueError(
                f"learning_rate x {gain} / ({OUT_SCALE[self.control]} x (1 - momentum)) is {step:.3g}, "
                f"above {MAX_LEARNING_STEP:g}, where the network diverges: lower learning_rate, "
                f"{gain} or momentum")
        return self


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


class TargetMotion:
    """The target's motion in one joint's coordinates, estimated from that joint's own signals.

    Each seen frame gives where the target is for this joint: its encoder angle when the
    image was taken plus the displacement the controller would command for the image
    error (reflex plus learned model, no lens). A least-squares parabola through the last
    ``window + 1`` positions says where it will be ``horizon`` frames on; the estimate is
    that displacement per frame. A fit that does not explain the positions (a jump, a
    flash, a still target's noise: residuals above a tenth of their range) gives 0, and
    so does a frame missing or unseen, until ``window + 1`` consecutive frames are known."""

    def __init__(self, window: int = 4, horizon: float = 2.0) -> None:
        self._where: deque[float] = deque(maxlen=window + 1)
        self._frame: int | None = None
        self.horizon = float(horizon)

    def reset(self) -> None:
        self._where.clear()
        self._frame = None

    def add(self, frame: int, where: float) -> float:
        """Record frame ``frame``'s target position; the motion per frame ahead (joint units)."""
        if self._frame is None or frame != self._frame + 1:
            self._where.clear()
        self._frame = frame
        self._where.append(where)
        if len(self._where) < (self._where.maxlen or 0):
            return 0.0
        y = np.asarray(self._where)
        x = np.arange(1 - y.size, 1, dtype=float)  # the newest frame at 0
        degree = 2 if y.size > 3 else 1
        basis = np.vander(x, degree + 1)
        if y.size > degree + 2:
            # Fitted beside the parabola, an alternation between even and odd frames is not
            # taken for motion: the plain parabola through 5 positions reads an alternation
            # of amplitude a as 1.7 a per frame of motion, and a lead of 2 frames of it fed
            # pan's vibration back to the eyes at 3.4 times its size.
            basis = np.column_stack([basis, (-1.0) ** x])
        fit, *_ = np.linalg.lstsq(basis, y, rcond=None)
        coef = fit[:degree + 1]
        spread = float(np.ptp(y))
        # The alternation counts as unexplained: a window it dominates gives no lead.
        residual = float(np.sqrt(np.mean((np.polyval(coef, x) - y) ** 2)))
        if spread == 0.0 or residual > 0.1 * spread:
            return 0.0
        return float(np.polyval(coef, self.horizon) - np.polyval(coef, 0.0)) / self.horizon


@dataclass
class _Playback:
    prototype: Prototype
    resume: ControllerMode
    blank: bool = False  # the target was unseen on the frame before it began, or since


class FelController:
    """Reflex plus a network that learns, on line, from the reflex's output."""

    def __init__(self, params: FelParams, mode: str = "adaptive") -> None:
        if params.joint not in JOINTS:
            raise ValueError(f"unknown joint {params.joint!r}")
        self.params = params
        self.mode: ControllerMode = _mode(mode)
        rng = np.random.default_rng(params.seed)
        out_scale = OUT_SCALE[params.control]
        in_scale = np.array([240.0, 240.0, 2000.0, 2000.0, 1.0, 5.0, out_scale, out_scale])
        self.net: Network | RadialLearner
        if params.learner == "radial":
            ceiling = np.inf if params.learned_gain_max is None else params.learned_gain_max * params.gain
            self.net = RadialLearner(params.sign, params.radial_rate, lead=float(params.delay_frames),
                                     lead_unit=params.gain, first_rate=params.radial_first_rate,
                                     floor=params.gain, ceiling=ceiling, learn_lead=not params.flow_reflex)
        else:
            self.net = Network(in_scale, out_scale, params.hidden, rng)
        self.out_scale = out_scale
        # (frame, what the learner needs to credit that frame's output, the command sent,
        # the encoder reading it was made from)
        self._history: deque[tuple[int, tuple[Any, ...] | None, float, float]] = deque(maxlen=32)
        self._credited: tuple[int, float] | None = None  # the last output credited: frame, its reading
        self._sent: deque[float] = deque([0.0, 0.0], maxlen=2)  # efference copy, newest first
        self._playback: _Playback | None = None
        self._next: Prototype | None = None  # a prototype waiting for its frame
        self._next_blank = False  # the target was unseen on a frame since it came
        self._seen_before = False  # the target was seen on the frame before
        self.motion = TargetMotion(params.predict_window, max(1.0, float(params.delay_frames)))
        self._q: deque[tuple[int, float]] = deque(maxlen=3)  # (frame, encoder), newest last
        self._period = 1.0 / 30.0  # the frame period, as the frames' own times say (the flow reflex's)
        self._last_t: tuple[int, float] | None = None
        self._schedule: list[tuple[int, str]] = []
        self._unseen = 0
        self.dominance = 0.0
        self.frames = 0
        self.divergences = 0  # times the network diverged and went back to good weights
        self._good = _copy(self.net.state())
        self._good_at = 0

    # ---- configuration --------------------------------------------------------------
    def set_mode(self, mode: str) -> None:
        self.mode = _mode(mode)
        if mode != "playback":
            self._playback = self._next = None

    def schedule(self, changes: list[tuple[int, str]]) -> None:
        """Switch to ``mode`` when frame ``frame`` comes (deterministic in lockstep, unlike a
        query sent at some wall time): e.g. hold pan until the vergences have learned."""
        for _, mode in changes:
            _mode(mode)
        self._schedule = sorted(changes)

    def update_params(self, updates: dict[str, object]) -> None:
        """Change settable parameters (validated together; nothing changes on error)."""
        self.params = updated(self.params, updates, SETTABLE)

    def config(self) -> dict[str, float | int | bool | str]:
        p = self.params
        values: dict[str, float | int | bool | str] = {k: getattr(p, k) for k in SETTABLE}
        values.update(control=p.control, learner=p.learner, hidden=p.hidden, updates=self.net.updates,
                      weight_norm=self.net.weight_norm(), dominance=self.dominance,
                      divergences=self.divergences)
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
        """Play a memory prototype from its frame on, then resume the current mode (until its
        frame, what the joint does now goes on; a later prototype replaces one still waiting)."""
        if prototype.joint != self.params.joint:
            raise ValueError(f"prototype for {prototype.joint}, this controller drives {self.params.joint}")
        newest = self._history[-1][0] if self._history else None
        if newest is not None and prototype.frame - newest > MAX_PLAYBACK_FRAMES:
            # Waiting that long would hold whatever plays now: a prototype starts soon or never.
            raise ValueError(f"prototype starts at frame {prototype.frame}, {prototype.frame - newest} "
                             f"frames after this controller's newest; at most {MAX_PLAYBACK_FRAMES}")
        self._next, self._next_blank = prototype, False

    def _playback_step(self, x: JointInput) -> Step | None:
        if self._next is not None and x.frame < self._next.frame:
            if x.seen and self._next_blank:
                self._next = None  # the target is back before the prototype's frame: it answered a gesture gone by
            self._next_blank = self._next_blank or not x.seen
        if self._next is not None and x.frame >= self._next.frame:
            resume = self._playback.resume if self._playback else self.mode
            self._playback = _Playback(self._next, resume, blank=not self._seen_before)
            self._next, self.mode = None, "playback"
        pb = self._playback
        if pb is None:
            return None
        proto = pb.prototype
        index = (x.frame - proto.frame) // proto.frames_per_sample
        pb.blank = pb.blank or not x.seen
        signal = x.error[0 if x.horizontal else 1]
        reappeared = x.seen and pb.blank
        departed = x.seen and proto.yield_px is not None and abs(signal) > proto.yield_px
        if index >= len(proto.values) or (x.frame > proto.frame and (reappeared or departed)):
            self._playback, self.mode = None, pb.resume
            return None
        value = proto.values[index]
        u = value - x.q if proto.kind == "position" else value
        if not (self.params.playback_reflex and x.seen):
            return Step(x.frame, proto.kind, value, 0.0, 0.0, u, 1.0, False)
        # FEL with the prototype in the network's place: u = u_fb + u_proto. The reflex's
        # command is in the controller's own units (a step to reach by the next frame in
        # position control, a rate in velocity control); the prototype's are its kind's.
        signal, u_fb = self.reflex(x)
        if proto.kind == "velocity" and self.params.control == "position":
            u_fb /= self._period
        elif proto.kind == "position" and self.params.control == "velocity":
            u_fb *= self._period
        return Step(x.frame, proto.kind, value + u_fb, signal, u_fb, u, 1.0, False)

    def step(self, x: JointInput) -> Step:
        """Answer frame ``x.frame``; learn from it if adaptive and the target is seen."""
        if self._q and self._q[-1][0] >= x.frame:
            self._q.clear()  # the frames went back (a restart of the plant)
        if self._last_t is not None and x.frame == self._last_t[0] + 1 and x.t > self._last_t[1]:
            # Averaged: frame times come rounded (to the ms on the head, 34, 32, 34 ms ...), and
            # a period alternating by 6 % made pan's flow reflex alternate with it.
            self._period += 0.05 * (x.t - self._last_t[1] - self._period)
        self._last_t = (x.frame, x.t)
        answer = self._step(x)
        self._q.append((x.frame, x.q))
        self._seen_before = x.seen
        return answer

    def _step(self, x: JointInput) -> Step:
        self.frames += 1
        while self._schedule and x.frame >= self._schedule[0][0]:
            self.set_mode(self._schedule.pop(0)[1])
        if self.mode == "playback" or self._next is not None:
            played = self._playback_step(x)
            if played is not None:
                self._remember(x.frame, None, played.u_nn + played.u_fb, x.q)
                return played
        self._unseen = 0 if x.seen else self._unseen + 1
        if self.mode == "held" or not x.seen:
            self.motion.reset()
            self._remember(x.frame, None, 0.0, x.q)
            p = self.params
            if self.mode != "held" and p.recentre_after_frames and self._unseen > p.recentre_after_frames:
                # Nothing seen for a while: an innate drift back towards rest, so a head
                # that lost its target (or turned to a limit) looks around again.
                target = x.q * (1.0 - p.recentre_rate)
                return Step(x.frame, "position", target, 0.0, 0.0, 0.0, self.dominance, False)
            return Step(x.frame, "hold", 0.0, 0.0, 0.0, 0.0, self.dominance, False)
        signal, u_fb = self.reflex(x)
        u_nn, cache = (0.0, None)
        # The radial learner learns from this frame before it acts on it: its updates are
        # large (a share of u_fb each), and acting on weights one update old made its
        # next command repeat the stale under-reach and get credited for it again, which
        # drove the first step into overshoot on the toy eye. The paper's network acts
        # first, as it always has.
        learn_first = isinstance(self.net, RadialLearner)
        learned = self._learn_step(x, u_fb) if learn_first else False
        if self.mode in ("adaptive", "fixed"):
            u_nn, cache = self._forward(x)
            if not abs(u_nn) <= DIVERGED_OUTPUT * self.out_scale:  # NaN too
                self._diverged()
                u_nn, cache = 0.0, None  # this frame gets the reflex alone
        if not learn_first:
            learned = self._learn_step(x, u_fb)
        u = u_fb + u_nn
        if self.params.null_damping and self.mode in ("adaptive", "fixed"):
            u -= self.params.null_damping * self._second_difference(x)
        share = abs(u_nn) / (abs(u_fb) + abs(u_nn)) if (u_fb or u_nn) else 0.0
        a = self.params.dominance_smoothing
        self.dominance = (1 - a) * self.dominance + a * share
        self._remember(x.frame, cache, u, x.q)
        if self.params.control == "position":
            return Step(x.frame, "position", x.q + u, signal, u_fb, u_nn, self.dominance, learned)
        return Step(x.frame, "velocity", u, signal, u_fb, u_nn, self.dominance, learned)

    def _second_difference(self, x: JointInput) -> float:
        """The joint's own q(k) − 2 q(k−1) + q(k−2): 4 a for a period-2 vibration of amplitude a,
        0 for motion at a steady speed (0 until three consecutive frames are known)."""
        if len(self._q) < 2 or self._q[-1][0] != x.frame - 1 or self._q[-2][0] != x.frame - 2:
            return 0.0
        q1, q2 = self._q[-1][1], self._q[-2][1]
        return x.q - 2.0 * q1 + q2

    def _learn_step(self, x: JointInput, u_fb: float) -> bool:
        """Learn from frame ``x`` if adaptive; keep known-good weights, fall back if diverged."""
        if self.mode != "adaptive":
            return False
        learned = self._learn(x, u_fb)
        if learned and not _finite(self.net.state()):
            self._diverged()
        elif learned and self.net.updates - self._good_at >= GOOD_EVERY:
            self._good, self._good_at = _copy(self.net.state()), self.net.updates
        return learned

    def _forward(self, x: JointInput) -> tuple[float, tuple[Any, ...]]:
        if isinstance(self.net, RadialLearner):
            axis = 0 if x.horizontal else 1
            s, r = x.error[axis], float(np.hypot(*x.error))
            motion = 0.0
            if self.params.flow_reflex:
                # The target's own image motion (vision removes the head's) through the velocity
                # reflex, per frame: the lead, held at the loop delay, follows it at the reflex's
                # crude gain. Innate, not learned: learned, it split the gaze between pan and the
                # eyes anywhere (the error constrains only their sum). Each vergence's own
                # estimate below already leaves out what pan does, so the eyes lead the rest.
                # As an input it still takes its share of each credit, so a pursuit's lag is
                # not all learned as gain.
                p = self.params
                motion = p.sign * p.velocity_gain * x.flow[axis] * self._period
            elif self.params.radial_predict:
                # Where the target is for this joint now: the encoder plus the displacement
                # the reflex and the learned gain would command (no lens, no model).
                still, _ = self.net.forward(s, r)
                motion = self.motion.add(x.frame, x.q + self.params.sign * self.params.gain * s + still)
            return self.net.forward(s, r, motion)
        return self.net.forward(self._features(x))

    def _learn(self, x: JointInput, u_fb: float) -> bool:
        """Credit ``u_fb`` to the network output of ``delay_frames`` frames ago.

        The paper's learner credits it always. The radial learner credits it only if the
        joint has reached the command that output produced (its own efference copy against
        its own encoder; no model): when the speed limit kept the joint from getting there,
        the reflex's "too little" is the motor's, not the network's, and crediting it drove
        the first-step gain into overshoot on the toy eye."""
        target = x.frame - self.params.delay_frames
        for past_frame, cache, sent, reading in self._history:
            if past_frame == target:
                if cache is None:
                    return False
                p = self.params
                if isinstance(self.net, RadialLearner):
                    if abs(x.q - sent) > np.radians(p.completion_tol_deg):
                        return False
                    if p.radial_credit_once:
                        last = self._credited
                        if last is not None and last[0] == target - 1 and abs(reading - last[1]) <= SAME_READING:
                            return False
                        self._credited = (target, reading)
                    self.net.learn(cache, u_fb)
                else:
                    self.net.learn(cache, u_fb, p.learning_rate, p.momentum, p.weight_decay)
                return True
        return False

    def _diverged(self) -> None:
        """Go back to the last known-good weights, without their momentum, and count it."""
        good = dict(self._good)
        for k in ("vW1", "vb1", "vw2", "vb2"):
            if k in good:
                good[k] = np.zeros_like(good[k])
        self.net.load(good)
        self._history.clear()  # its caches belong to the diverged weights
        self.divergences += 1

    def _remember(self, frame: int, cache: tuple[Any, ...] | None, u: float, q: float) -> None:
        """Keep frame ``frame``'s output ``u``, made from encoder reading ``q``, for its credit."""
        self._history.append((frame, cache, q + u, q))
        self._sent.appendleft(u)

    # ---- checkpoints ------------------------------------------------------------------
    def save(self, path: Path) -> None:
        """Write weights, momentum and settings atomically (a crash never leaves half a file).

        The file it replaces is kept as :func:`last_good` (it was written by this method, so
        it was finite). Non-finite weights are never written: :class:`CheckpointError`."""
        path = Path(path)
        state = self.net.state()
        if not _finite(state) or not np.isfinite(self.dominance):
            raise CheckpointError(f"not saving {path}: the network's weights are not finite")
        meta = {"params": self.params.model_dump(), "mode": self.mode, "dominance": self.dominance}
        if path.is_file():  # a hard link, renamed into place: ``path`` itself never goes away
            keep = last_good(path)
            link = keep.with_name(f".{keep.name}.{os.getpid()}.tmp")
            link.unlink(missing_ok=True)
            os.link(path, link)
            os.replace(link, keep)
        with atomic_writer(path) as f:
            # (numpy's stub: a key of the state might be allow_pickle)
            np.savez(f, meta=np.array(json.dumps(meta)), **state)  # type: ignore[arg-type]

    def restore(self, path: Path) -> list[str]:
        """Load the checkpoint at ``path``, or its last good copy if it is unusable.

        No file at ``path`` means a fresh start (deleting the checkpoint is how one asks
        for it). An unusable file (unreadable, truncated, not finite, invalid settings) is
        renamed ``<name>.corrupt`` and does not stop the controller: it goes on with the
        last good copy, or with its initial weights if that is unusable too. Returns one
        line for each file set aside. A readable checkpoint of another joint or network
        shape raises :class:`CheckpointError` (it is someone else's, and is left alone).
        """
        path = Path(path)
        problems: list[str] = []
        if not path.is_file():
            return problems
        for candidate in (path, last_good(path)):
            if not candidate.is_file():
                continue
            try:
                saved, meta, state = _read(candidate)
            except CheckpointError as exc:
                aside = candidate.with_name(candidate.name + ".corrupt")
                os.replace(candidate, aside)
                problems.append(f"checkpoint {candidate} is unusable ({exc}); moved to {aside}")
                continue
            self._check_same(candidate, saved, state)
            self.net.load(state)
            self.params = saved.model_copy(update={"seed": self.params.seed})
            self.mode = _mode(meta["mode"]) if meta["mode"] != "playback" else "adaptive"
            self.dominance = float(meta["dominance"])
            self._good, self._good_at = _copy(self.net.state()), self.net.updates
            if candidate != path:
                problems.append(f"restored the last good copy {candidate} instead")
            return problems
        if problems:
            problems.append("no usable checkpoint left: starting from initial weights "
                            f"(delete {path.name}.corrupt once looked at)")
        return problems

    def _check_same(self, where: Path, saved: FelParams, state: dict[str, np.ndarray]) -> None:
        if saved.joint != self.params.joint or saved.control != self.params.control:
            raise CheckpointError(
                f"checkpoint is for {saved.joint}/{saved.control} ({where}), this controller is "
                f"{self.params.joint}/{self.params.control}: give another --checkpoint, or delete it")
        if saved.learner != self.params.learner:
            raise CheckpointError(
                f"checkpoint {where} holds the {saved.learner!r} learner, this controller runs "
                f"{self.params.learner!r}: give another --checkpoint, or delete it")
        if isinstance(self.net, RadialLearner):
            if state["radial_w"].shape != self.net.w.shape:
                raise CheckpointError(f"checkpoint {where} holds another radial code than this controller's")
            return
        assert isinstance(self.net, Network)
        if state["W1"].shape != self.net.W1.shape or state["in_scale"].shape != self.net.in_scale.shape:
            raise CheckpointError(
                f"checkpoint {where} holds a network of shape {state['W1'].shape}, this controller's "
                f"is {self.net.W1.shape}: give another --checkpoint, or delete it")


def last_good(path: Path) -> Path:
    """Where :meth:`FelController.save` keeps the checkpoint it replaced."""
    path = Path(path)
    return path.with_name(f"{path.stem}.last-good{path.suffix}")


_STATE_KEYS = ("in_scale", "out_scale", "W1", "b1", "w2", "b2", "vW1", "vb1", "vw2", "vb2", "updates")
_RADIAL_KEYS = ("radial_w", "radial_lead", "radial_visits", "radial_centres", "updates")


def _read(path: Path) -> tuple[FelParams, dict[str, Any], dict[str, np.ndarray]]:
    """A checkpoint's settings, meta and arrays; :class:`CheckpointError` if unusable."""
    try:
        with np.load(path, allow_pickle=False) as data:
            state = {k: np.asarray(data[k]) for k in data.files}
        meta = json.loads(str(state.pop("meta")))
        saved = FelParams.model_validate(meta["params"])
        missing = [k for k in (_RADIAL_KEYS if saved.learner == "radial" else _STATE_KEYS) if k not in state]
        dominance, mode = float(meta["dominance"]), meta["mode"]
    except Exception as exc:  # numpy, zipfile, json and pydantic each raise their own
        raise CheckpointError(f"{type(exc).__name__}: {str(exc)[:200]}") from exc
    if missing:
        raise CheckpointError(f"it lacks {missing}")
    try:
        _mode(mode)
    except ValueError as exc:
        raise CheckpointError(f"its mode: {exc}") from None
    if not _finite(state) or not np.isfinite(dominance):
        raise CheckpointError("its weights are not finite")
    return saved, meta, state


def _finite(state: dict[str, np.ndarray]) -> bool:
    """Every value of every array finite. Checked on each learning step, so the common case
    is cheap: a finite total means no NaN and no infinity anywhere (either would make it
    NaN or infinite); only a total that is not finite (a bad value, or finite ones whose
    sum overflows) gets the value-by-value look."""
    arrays = [np.asarray(v, float) for v in state.values()]
    with np.errstate(over="ignore", invalid="ignore"):  # (an overflow here is no news)
        if math.isfinite(sum(float(a.sum()) for a in arrays)):
            return True
    return all(bool(np.isfinite(a).all()) for a in arrays)


def _copy(state: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    return {k: np.array(v, copy=True) for k, v in state.items()}
