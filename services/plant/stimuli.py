"""Seeded stimulus scripts: what the head sees, scripted inside the plant's world.

A :class:`Scenario` (a pydantic model, or a YAML/JSON file of one) names one
stimulus with its parameters, a seed and a duration. :func:`make_stimulus` turns it
into an object with ``targets(t, gaze=None) -> list[TargetSpec]`` (empty while
nothing is shown) and ``label(t)`` (the scorer-only name of what is being shown).

Positions are world coordinates (see :mod:`.kinematics`); the head sits at the
origin looking along +x. Every random choice comes from the scenario's seed through
``numpy.random.SeedSequence``; the peripheral flashes draw each flash's place from
its own child stream, so results do not depend on how often ``targets`` is called.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Annotated, Literal

import numpy as np
import pybullet
import yaml
from pydantic import BaseModel, ConfigDict, Field, SerializerFunctionWrapHandler, model_serializer

from escher.services.optics.description import HeadSource
from escher.services.optics.render import TargetSpec

Vec3 = tuple[float, float, float]
#: Where the head's eyes are at rest, roughly (used as the centre of the stimuli).
HEAD_CENTRE: Vec3 = (0.0, 0.0, 0.13)


class _Params(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")


class FixedLight(_Params):
    """A pin-point light that does not move (for tests and calibration)."""

    kind: Literal["fixed_light"] = "fixed_light"
    position: Vec3 = (1.5, 0.0, 0.13)
    radius: float = Field(0.0, ge=0)
    intensity: float = Field(255.0, ge=0, le=255)


class SmoothLight(_Params):
    """A pin-point light moved smoothly at random (§3.4's manually moved light).

    Azimuth and elevation about the head centre are each a sum of ``components``
    sinusoids with random frequencies in ``freq_hz`` and random phases, scaled so
    the peak excursion is about ``amplitude_deg``; the distance wanders the same
    way within ``distance_m``.
    """

    kind: Literal["smooth_light"] = "smooth_light"
    amplitude_deg: float = Field(15.0, ge=0)
    freq_hz: tuple[float, float] = (0.05, 0.4)
    components: int = Field(3, ge=1)
    distance_m: tuple[float, float] = (1.0, 2.0)
    radius: float = Field(0.0, ge=0)
    intensity: float = Field(255.0, ge=0, le=255)


class PeripheralFlashes(_Params):
    """Bright objects appearing at random times and places, ≥ ``min_offset_deg`` from the gaze (§3.4, Fig 5).

    Flash i appears at ``first_s + sum of gaps`` (gaps uniform in ``gap_s``), stays
    ``duration_s`` and is placed when it appears, at an angle from the current gaze
    uniform in [min_offset_deg, max_offset_deg], in a random direction around it, at
    a distance uniform in ``distance_m`` from the gaze origin.
    """

    kind: Literal["peripheral_flashes"] = "peripheral_flashes"
    first_s: float = Field(0.5, ge=0)
    gap_s: tuple[float, float] = (1.0, 2.0)
    duration_s: float = Field(1.0, gt=0)
    min_offset_deg: float = Field(20.0, ge=0)
    max_offset_deg: float = Field(40.0, ge=0)
    max_from_ahead_deg: float = Field(
        35.0, gt=0, le=90,
        description="keep flashes within this angle of straight ahead, so the gaze does not "
                    "random-walk to the joint limits over many flashes")
    distance_m: tuple[float, float] = (1.0, 2.0)
    radius: float = Field(0.03, ge=0)
    intensity: float = Field(255.0, ge=0, le=255)


class PendulumParams(_Params):
    """A real PyBullet pendulum swinging across the head's view (§3.5)."""

    kind: Literal["pendulum"] = "pendulum"
    pivot: Vec3 = (1.5, 0.0, 0.73)
    length_m: float = Field(0.6, gt=0)
    amplitude_deg: float = Field(25.0, ge=0, lt=90)
    plane: Literal["frontal", "sagittal"] = "frontal"
    bob_radius: float = Field(0.02, ge=0)
    intensity: float = Field(255.0, ge=0, le=255)


class Gestures(_Params):
    """Gestures (horizontal, vertical, circular, in depth), each between blank periods (§4.2).

    Gesture kinds are drawn at random from ``kinds``; amplitude (m) and duration (s)
    are uniform in their ranges; each performs ``cycles`` periods about ``centre``.
    """

    kind: Literal["gestures"] = "gestures"
    kinds: tuple[Literal["horizontal", "vertical", "circular", "depth"], ...] = (
        "horizontal",
        "vertical",
        "circular",
        "depth",
    )
    centre: Vec3 = (1.2, 0.0, 0.13)
    amplitude_m: tuple[float, float] = (0.1, 0.3)
    duration_s: tuple[float, float] = (1.5, 3.0)
    cycles: tuple[int, int] = (1, 3)
    blank_s: tuple[float, float] = (0.5, 1.0)
    radius: float = Field(0.0, ge=0)
    intensity: float = Field(255.0, ge=0, le=255)


StimulusParams = Annotated[
    FixedLight | SmoothLight | PeripheralFlashes | PendulumParams | Gestures, Field(discriminator="kind")
]


class Scenario(BaseModel):
    """One stimulus script: parameters, seed and duration (s), and optionally the head it runs on.

    ``head`` names a head description (:mod:`escher.services.optics.description`): a file's
    path (relative to the scenario file's folder) or the description inline; None, the
    default, is ESCHeR's head and is left out of the dumped scenario (so every scenario
    written before heads could be named dumps as it did).
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    name: str = "scenario"
    seed: int = 0
    duration_s: float = Field(30.0, gt=0)
    stimulus: StimulusParams = Field(default_factory=SmoothLight)
    head: HeadSource | None = Field(None, description="the head description the plant runs (None: ESCHeR's)")

    @model_serializer(mode="wrap")
    def _without_default_head(self, handler: SerializerFunctionWrapHandler) -> object:
        data = handler(self)
        if self.head is None and isinstance(data, dict):
            data.pop("head", None)
        return data

    @classmethod
    def from_file(cls, path: str | Path) -> "Scenario":
        """Load a scenario from a ``.yaml``/``.yml`` or ``.json`` file (a head path in it is
        taken relative to the file's folder)."""
        p = Path(path)
        text = p.read_text()
        data = json.loads(text) if p.suffix == ".json" else yaml.safe_load(text)
        scenario = cls.model_validate(data)
        if isinstance(scenario.head, str) and not Path(scenario.head).is_absolute():
            scenario = scenario.model_copy(update={"head": str((p.parent / scenario.head).resolve())})
        return scenario


class Stimulus:
    """Base of the stimulus scripts; subclasses override :meth:`targets` and maybe :meth:`label`."""

    def targets(self, t: float, gaze: tuple[np.ndarray, np.ndarray] | None = None) -> list[TargetSpec]:
        """Targets shown at sim time ``t``; ``gaze`` is (origin, unit direction) where needed."""
        raise NotImplementedError

    def label(self, t: float) -> str | None:
        """Scorer-only name of what is shown at ``t`` (None when nothing is)."""
        return self.__class__.__name__.lower() if self.targets(t) else None


def _direction(azimuth: float, elevation: float) -> np.ndarray:
    return np.array([math.cos(elevation) * math.cos(azimuth), math.cos(elevation) * math.sin(azimuth),
                     math.sin(elevation)])


class FixedLightStimulus(Stimulus):
    def __init__(self, p: FixedLight):
        self.p = p

    def targets(self, t: float, gaze: tuple[np.ndarray, np.ndarray] | None = None) -> list[TargetSpec]:
        return [TargetSpec(self.p.position, self.p.radius, self.p.intensity, "fixed_light")]


class SmoothLightStimulus(Stimulus):
    """Sum-of-sinusoids light path; a pure function of t."""

    def __init__(self, p: SmoothLight, rng: np.random.Generator):
        self.p = p
        n = p.components
        self._f = rng.uniform(*p.freq_hz, size=(3, n))
        self._phase = rng.uniform(0.0, 2.0 * math.pi, size=(3, n))
        w = rng.uniform(0.5, 1.0, size=(3, n))
        self._w = w / w.sum(axis=1, keepdims=True)

    def _wave(self, t: float) -> np.ndarray:
        return (self._w * np.sin(2.0 * math.pi * self._f * t + self._phase)).sum(axis=1)

    def position(self, t: float) -> np.ndarray:
        a, e, s = self._wave(t)
        amp = math.radians(self.p.amplitude_deg)
        lo, hi = self.p.distance_m
        dist = 0.5 * (lo + hi) + 0.5 * (hi - lo) * s
        return np.asarray(HEAD_CENTRE) + dist * _direction(amp * a, amp * e)

    def targets(self, t: float, gaze: tuple[np.ndarray, np.ndarray] | None = None) -> list[TargetSpec]:
        return [TargetSpec(tuple(self.position(t)), self.p.radius, self.p.intensity, "smooth_light")]


class PeripheralFlashesStimulus(Stimulus):
    """Flashes placed at onset relative to the gaze then; stateful, but order-independent."""

    def __init__(self, p: PeripheralFlashes, seed: int, duration_s: float):
        self.p = p
        ss = np.random.SeedSequence(seed)
        timing, places = ss.spawn(2)
        rng = np.random.default_rng(timing)
        onsets, t = [], p.first_s
        while t < duration_s:
            onsets.append(t)
            t += p.duration_s + rng.uniform(*p.gap_s)
        self.onsets = onsets
        self._streams = places.spawn(len(onsets))
        self._placed: dict[int, np.ndarray] = {}

    def _active(self, t: float) -> int | None:
        for i, on in enumerate(self.onsets):
            if on <= t < on + self.p.duration_s:
                return i
        return None

    def _place(self, i: int, gaze: tuple[np.ndarray, np.ndarray] | None) -> np.ndarray:
        origin, direction = gaze if gaze is not None else (np.asarray(HEAD_CENTRE), np.array([1.0, 0.0, 0.0]))
        g = np.asarray(direction, float) / np.linalg.norm(direction)
        rng = np.random.default_rng(self._streams[i])
        off = math.radians(rng.uniform(self.p.min_offset_deg, self.p.max_offset_deg))
        arounds = rng.uniform(0.0, 2.0 * math.pi, 32)
        dist = rng.uniform(*self.p.distance_m)
        # Orthonormal basis around the gaze; +z-ish "up" unless gazing vertically.
        up = np.array([0.0, 0.0, 1.0]) if abs(g[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
        e1 = np.cross(up, g)
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(g, e1)
        ahead = np.array([1.0, 0.0, 0.0])
        limit = math.cos(math.radians(self.p.max_from_ahead_deg))
        candidates = [math.cos(off) * g + math.sin(off) * (math.cos(a) * e1 + math.sin(a) * e2) for a in arounds]
        # The first seeded direction that stays near straight ahead, else the nearest to it.
        d = next((c for c in candidates if c @ ahead >= limit), max(candidates, key=lambda c: c @ ahead))
        return np.asarray(origin, float) + dist * d

    def targets(self, t: float, gaze: tuple[np.ndarray, np.ndarray] | None = None) -> list[TargetSpec]:
        i = self._active(t)
        if i is None:
            return []
        if i not in self._placed:
            self._placed[i] = self._place(i, gaze)
        return [TargetSpec(tuple(self._placed[i]), self.p.radius, self.p.intensity, f"flash_{i}")]

    def label(self, t: float) -> str | None:
        i = self._active(t)
        return None if i is None else f"flash_{i}"


class PendulumStimulus(Stimulus):
    """A pendulum body in the head's physics client; ``targets`` reads the bob's current position.

    The head's ``step_to`` steps it, so call ``targets`` at the time the physics is at.
    """

    def __init__(self, p: PendulumParams, client: object):
        self.p = p
        self.client = client
        c = client
        # Joint at the pivot; the bob (mass and shape) hangs length_m below it.
        bob = c.createCollisionShape(  # type: ignore[attr-defined]
            pybullet.GEOM_SPHERE, radius=max(p.bob_radius, 0.005), collisionFramePosition=(0.0, 0.0, -p.length_m)
        )
        axis = (1.0, 0.0, 0.0) if p.plane == "frontal" else (0.0, 1.0, 0.0)
        self.body = c.createMultiBody(  # type: ignore[attr-defined]
            baseMass=0.0,
            basePosition=p.pivot,
            linkMasses=[0.2],
            linkCollisionShapeIndices=[bob],
            linkVisualShapeIndices=[-1],
            linkPositions=[(0.0, 0.0, 0.0)],
            linkOrientations=[(0.0, 0.0, 0.0, 1.0)],
            linkInertialFramePositions=[(0.0, 0.0, -p.length_m)],
            linkInertialFrameOrientations=[(0.0, 0.0, 0.0, 1.0)],
            linkParentIndices=[0],
            linkJointTypes=[pybullet.JOINT_REVOLUTE],
            linkJointAxis=[axis],
        )
        c.changeDynamics(self.body, 0, linearDamping=0.0, angularDamping=0.0, jointDamping=0.0)  # type: ignore[attr-defined]
        c.changeDynamics(self.body, 0, collisionMargin=0.0)  # type: ignore[attr-defined]
        c.setCollisionFilterGroupMask(self.body, 0, 0, 0)  # type: ignore[attr-defined]
        c.setJointMotorControl2(self.body, 0, pybullet.VELOCITY_CONTROL, force=0.0)  # type: ignore[attr-defined]
        c.resetJointState(self.body, 0, math.radians(p.amplitude_deg), 0.0)  # type: ignore[attr-defined]

    def position(self) -> np.ndarray:
        state = self.client.getLinkState(self.body, 0, computeForwardKinematics=True)  # type: ignore[attr-defined]
        return np.array(state[0])  # the link's centre of mass: the bob

    def targets(self, t: float, gaze: tuple[np.ndarray, np.ndarray] | None = None) -> list[TargetSpec]:
        return [TargetSpec(tuple(self.position()), self.p.bob_radius, self.p.intensity, "pendulum")]

    def label(self, t: float) -> str | None:
        return "pendulum"


class GesturesStimulus(Stimulus):
    """A pre-drawn sequence of (blank, gesture, blank) segments; a pure function of t."""

    def __init__(self, p: Gestures, rng: np.random.Generator, duration_s: float):
        self.p = p
        self.segments: list[tuple[float, float, str, float, int]] = []  # start, end, kind, amplitude, cycles
        t = rng.uniform(*p.blank_s)
        while True:
            kind = str(p.kinds[int(rng.integers(len(p.kinds)))])
            dur = float(rng.uniform(*p.duration_s))
            amp = float(rng.uniform(*p.amplitude_m))
            cycles = int(rng.integers(p.cycles[0], p.cycles[1] + 1))
            if t + dur > duration_s:
                break
            self.segments.append((t, t + dur, kind, amp, cycles))
            t += dur + float(rng.uniform(*p.blank_s))

    def _segment(self, t: float) -> tuple[float, float, str, float, int] | None:
        for seg in self.segments:
            if seg[0] <= t < seg[1]:
                return seg
        return None

    def position(self, t: float) -> np.ndarray | None:
        seg = self._segment(t)
        if seg is None:
            return None
        start, end, kind, amp, cycles = seg
        ph = 2.0 * math.pi * cycles * (t - start) / (end - start)
        off = {
            "horizontal": (0.0, amp * math.sin(ph), 0.0),
            "vertical": (0.0, 0.0, amp * math.sin(ph)),
            "circular": (0.0, amp * math.sin(ph), amp * (1.0 - math.cos(ph)) - amp),
            "depth": (amp * math.sin(ph), 0.0, 0.0),
        }[kind]
        return np.asarray(self.p.centre) + np.asarray(off)

    def targets(self, t: float, gaze: tuple[np.ndarray, np.ndarray] | None = None) -> list[TargetSpec]:
        pos = self.position(t)
        if pos is None:
            return []
        return [TargetSpec(tuple(pos), self.p.radius, self.p.intensity, self.label(t))]

    def label(self, t: float) -> str | None:
        seg = self._segment(t)
        return None if seg is None else seg[2]


def make_stimulus(scenario: Scenario, client: object | None = None) -> Stimulus:
    """The stimulus object of ``scenario``; the pendulum needs the head's physics ``client``."""
    p = scenario.stimulus
    rng = np.random.default_rng(scenario.seed)
    if isinstance(p, FixedLight):
        return FixedLightStimulus(p)
    if isinstance(p, SmoothLight):
        return SmoothLightStimulus(p, rng)
    if isinstance(p, PeripheralFlashes):
        return PeripheralFlashesStimulus(p, scenario.seed, scenario.duration_s)
    if isinstance(p, PendulumParams):
        if client is None:
            raise ValueError("the pendulum stimulus needs the head's physics client (Head.client)")
        return PendulumStimulus(p, client)
    return GesturesStimulus(p, rng, scenario.duration_s)
