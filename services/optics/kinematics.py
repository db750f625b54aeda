"""Head configuration and exact forward kinematics (numpy only).

Frames
------
World: right-handed, +z up, +x the head's rest gaze direction (forward), +y to the
head's left; the origin is the foot of the pan axis.

Joints, in chain order (angles in rad, 0 = looking straight ahead):

- ``pan`` about world +z at the origin; positive turns the head to its left;
- ``tilt`` about the pan platform's −y axis, ``tilt_height`` above the origin;
  positive looks up;
- ``vergence_left`` / ``vergence_right`` about the tilted platform's +z axis, at
  ``(eye_forward, ±baseline/2, eye_height)`` in the tilt frame (left eye at +y);
  positive turns that eye to the left, so converging means left < 0 < right.

Each camera's optical centre lies on its vergence axis at the joint origin. Its
camera frame (see :mod:`.lens`) has +z along the eye link's +x, +x along the link's
−y (image right), +y along the link's −z (image down). A rotation matrix ``R``
returned here maps camera-frame vectors to world vectors: ``d_world = R @ d_cam``.
"""

from __future__ import annotations

import math
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

JOINTS: tuple[str, ...] = ("pan", "tilt", "vergence_left", "vergence_right")
EYES: tuple[str, ...] = ("left", "right")
Eye = Literal["left", "right"]
EYE_JOINT: dict[str, str] = {"left": "vergence_left", "right": "vergence_right"}

#: Eye-link axes to camera axes: columns are the camera's x, y, z in link coordinates.
LINK_TO_CAMERA = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


class JointLimits(BaseModel):
    """Range, speed and torque of one joint (degrees for readability; SI accessors)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    lower_deg: float
    upper_deg: float
    max_speed_deg_s: float = Field(gt=0)
    max_torque_nm: float = Field(gt=0)

    @model_validator(mode="after")
    def _ordered(self) -> "JointLimits":
        if not self.lower_deg < self.upper_deg:
            raise ValueError(f"lower_deg must be < upper_deg, got {self.lower_deg} >= {self.upper_deg}")
        return self

    @property
    def lower(self) -> float:
        return math.radians(self.lower_deg)

    @property
    def upper(self) -> float:
        return math.radians(self.upper_deg)

    @property
    def max_speed(self) -> float:
        return math.radians(self.max_speed_deg_s)


def _default_limits() -> dict[str, JointLimits]:
    # Human-like: eyes reach saccadic speeds (humans peak near 700 deg/s), the
    # neck (pan) is slower; torques are generous so the servo, not the motor,
    # limits the motion of these light links.
    eye = JointLimits(lower_deg=-45, upper_deg=45, max_speed_deg_s=600, max_torque_nm=1.0)
    return {
        "pan": JointLimits(lower_deg=-90, upper_deg=90, max_speed_deg_s=200, max_torque_nm=20.0),
        "tilt": JointLimits(lower_deg=-45, upper_deg=45, max_speed_deg_s=200, max_torque_nm=10.0),
        "vergence_left": eye,
        "vergence_right": eye,
    }


class HeadConfig(BaseModel):
    """Everything the simulated head is made of; defaults give an ESCHeR-scale head.

    Geometry in metres, servo and frame rates in Hz, times in seconds.
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    baseline: float = Field(0.10, gt=0, description="distance between the vergence axes (human: 0.063)")
    tilt_height: float = Field(0.10, ge=0, description="tilt axis above the pan base")
    eye_height: float = Field(0.03, description="vergence joints above the tilt axis")
    eye_forward: float = Field(0.0, description="vergence joints in front of the tilt axis")
    limits: dict[str, JointLimits] = Field(default_factory=_default_limits)
    servo_hz: float = Field(500.0, gt=0, description="servo loop rate (ESCHeR's transputers: 500 Hz)")
    frame_rate_hz: float = Field(30.0, gt=0, description="camera frame rate; position moves end on frames")
    watchdog_s: float = Field(0.2, gt=0, description="a joint without commands for this long is held")
    gravity: float = Field(9.81, ge=0, description="m/s^2 along world -z (the pendulum needs it)")
    initial_q: dict[str, float] = Field(default_factory=lambda: {j: 0.0 for j in JOINTS})

    @model_validator(mode="after")
    def _complete(self) -> "HeadConfig":
        for name, table in (("limits", self.limits), ("initial_q", self.initial_q)):
            if set(table) != set(JOINTS):
                raise ValueError(f"{name} must name exactly the joints {JOINTS}, got {sorted(table)}")
        for j, q in self.initial_q.items():
            lim = self.limits[j]
            if not (math.isfinite(q) and lim.lower <= q <= lim.upper):
                raise ValueError(f"initial_q[{j!r}] = {q} is outside [{lim.lower}, {lim.upper}] rad")
        return self

    def eye_offset(self, eye: str) -> np.ndarray:
        """Vergence joint origin of ``eye`` in the tilt frame."""
        side = {"left": 0.5, "right": -0.5}[eye]
        return np.array([self.eye_forward, side * self.baseline, self.eye_height])


def rot_z(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rot_tilt(a: float) -> np.ndarray:
    """Rotation by ``a`` about −y (positive tips +x towards +z: looking up)."""
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, -s], [0.0, 1.0, 0.0], [s, 0.0, c]])


def tilt_frame(config: HeadConfig, q: dict[str, float]) -> tuple[np.ndarray, np.ndarray]:
    """World position and rotation of the tilted platform (the vergence joints' parent)."""
    r_pan = rot_z(q["pan"])
    pos = r_pan @ np.array([0.0, 0.0, config.tilt_height])
    return pos, r_pan @ rot_tilt(q["tilt"])


def eye_pose(config: HeadConfig, q: dict[str, float], eye: str) -> tuple[np.ndarray, np.ndarray]:
    """Camera centre (world, m) and camera-to-world rotation of ``eye`` at joint angles ``q``."""
    p_t, r_t = tilt_frame(config, q)
    pos = p_t + r_t @ config.eye_offset(eye)
    r_link = r_t @ rot_z(q[EYE_JOINT[eye]])
    return pos, r_link @ LINK_TO_CAMERA


def gaze_ray(config: HeadConfig, q: dict[str, float]) -> tuple[np.ndarray, np.ndarray]:
    """Cyclopean gaze: origin midway between the eyes and the mean optical axis (unit)."""
    pl, rl = eye_pose(config, q, "left")
    pr, rr = eye_pose(config, q, "right")
    d = rl[:, 2] + rr[:, 2]
    return 0.5 * (pl + pr), d / np.linalg.norm(d)
