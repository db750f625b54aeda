"""Scoring from recordings: every figure of a report is recomputed from ``run.mcap`` alone.

The scorer is the only place, besides the plant and the oracle, that may use the model:
it reads ground truth (angles from the optical axis) and converts with the lens's
resolution curve where it needs degrees, as the paper did. It never feeds anything back.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from escher.errors import DecodeError
from escher.schemas.codec import decode_any
from escher.schemas.messages import EYES, JOINTS, FelDiagnostics, GroundTruth, JointCommand, TargetObservation
from escher.services.plant.lens import LensModel
from escher.services.recorder.read import Report, read_messages

FOVEA_DEG = 2.5


@dataclass
class RunData:
    """A run's per-frame series (index = frame; NaN where nothing was recorded)."""

    frames: int
    t: np.ndarray
    ecc: dict[str, np.ndarray]  # true eccentricity per eye, deg
    horizontal: dict[str, np.ndarray]  # true horizontal angle per eye, rad (image right +)
    visible: dict[str, np.ndarray]
    label: list[str | None]
    seen: dict[str, np.ndarray]  # vision saw the target
    error: dict[str, np.ndarray]  # vision's error (x, y) px, shape (frames, 2)
    q: dict[str, np.ndarray]  # true joint angles, rad
    command: dict[str, np.ndarray]  # commanded value
    u_fb: dict[str, np.ndarray]
    u_nn: dict[str, np.ndarray]
    dominance: dict[str, np.ndarray]
    kind: dict[str, list[str]] = field(default_factory=dict)
    problems: list[str] = field(default_factory=list)

    @property
    def period(self) -> float:
        return float(np.nanmedian(np.diff(self.t))) if self.frames > 1 else 1 / 30

    def window(self, start_s: float) -> np.ndarray:
        return self.t >= start_s


def load(path: Path) -> RunData:
    """Read a run's recording into per-frame arrays."""
    report = Report(Path(path))
    messages = []
    for rec in read_messages(Path(path), report):
        try:
            messages.append(decode_any(rec.payload))
        except DecodeError:
            report.problems.append(f"undecodable payload on {rec.key}")
    truths = [m for m in messages if isinstance(m, GroundTruth)]
    if not truths:
        raise ValueError(f"{path} holds no ground truth: not a run recording")
    n = max(m.frame for m in truths) + 1
    nan = lambda: np.full(n, np.nan)  # noqa: E731
    data = RunData(
        frames=n, t=nan(), ecc={e: nan() for e in EYES}, horizontal={e: nan() for e in EYES}, visible={e: np.zeros(n, bool) for e in EYES},
        label=[None] * n, seen={e: np.zeros(n, bool) for e in EYES},
        error={e: np.full((n, 2), np.nan) for e in EYES}, q={j: nan() for j in JOINTS},
        command={j: nan() for j in JOINTS}, u_fb={j: nan() for j in JOINTS}, u_nn={j: nan() for j in JOINTS},
        dominance={j: nan() for j in JOINTS}, kind={j: [""] * n for j in JOINTS},
        problems=list(report.problems) + ([report.stopped] if report.stopped else []),
    )
    for m in truths:
        k = m.frame
        data.t[k] = m.t
        data.label[k] = m.label if m.present else None
        for j, q in m.joints.items():
            data.q[j][k] = q
        for eye, tr in m.eyes.items():
            data.ecc[eye][k] = math.degrees(tr.eccentricity)
            data.horizontal[eye][k] = tr.horizontal
            data.visible[eye][k] = tr.visible
    for m in messages:
        if isinstance(m, TargetObservation) and m.frame < n:
            data.seen[m.eye][m.frame] = m.seen
            if m.seen:
                data.error[m.eye][m.frame] = m.error
        elif isinstance(m, JointCommand) and m.frame < n:
            data.command[m.joint][m.frame] = m.value
            data.u_fb[m.joint][m.frame] = m.u_fb
            data.u_nn[m.joint][m.frame] = m.u_nn
            data.kind[m.joint][m.frame] = m.kind
        elif isinstance(m, FelDiagnostics) and m.frame < n:
            data.dominance[m.joint][m.frame] = m.dominance
    return data


# ---------------------------------------------------------------------------- metrics


def rms_px(data: RunData, eyes: tuple[str, ...], start_s: float) -> float:
    """Root mean square of the visual error about the image centre (px), both components."""
    w = data.window(start_s)
    sq = np.concatenate([np.nansum(data.error[e][w] ** 2, axis=1)[data.seen[e][w]] for e in eyes])
    return float(np.sqrt(np.mean(sq))) if sq.size else math.nan


def error_power(data: RunData, eye: str, window_s: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """(window centre times, mean of ex² + ey² per window): the paper's Fig 4 quantity."""
    per = max(1, int(round(window_s / data.period)))
    sq = np.where(data.seen[eye], np.nansum(data.error[eye] ** 2, axis=1), np.nan)
    starts = range(0, data.frames - per + 1, per)
    times = np.array([np.nanmean(data.t[s:s + per]) for s in starts])
    power = np.array([np.nanmean(sq[s:s + per]) if np.any(~np.isnan(sq[s:s + per])) else np.nan for s in starts])
    return times, power


def dominance_time(data: RunData, joint: str, threshold: float = 0.5) -> float:
    """First time the network's (smoothed) share of the command reaches ``threshold``."""
    above = np.flatnonzero(data.dominance[joint] >= threshold)
    return float(data.t[above[0]]) if above.size else math.nan


def residual_deg(data: RunData, eye: str, start_s: float) -> tuple[float, float]:
    """(max, RMS) of the eye's true angular error while the target is visible, deg."""
    w = data.window(start_s) & data.visible[eye] & ~np.isnan(data.ecc[eye])
    e = data.ecc[eye][w]
    return (float(np.max(e)), float(np.sqrt(np.mean(e**2)))) if e.size else (math.nan, math.nan)


@dataclass(frozen=True)
class Acquisition:
    onset_s: float
    start_deg: dict[str, float]
    frames: dict[str, float]  # frames to bring the target into the fovea (inf: not within the flash)


def acquisitions(data: RunData, start_s: float = 0.0) -> list[Acquisition]:
    """Per flash: each eye's frames from onset until the target is inside the 2.5° fovea."""
    out = []
    k = 0
    while k < data.frames:
        lab = data.label[k]
        if lab is None or (k > 0 and data.label[k - 1] == lab):
            k += 1
            continue
        end = k
        while end < data.frames and data.label[end] == lab:
            end += 1
        if data.t[k] >= start_s:
            frames, start = {}, {}
            for eye in EYES:
                ecc = data.ecc[eye][k:end]
                inside = np.flatnonzero(ecc < FOVEA_DEG)
                frames[eye] = float(inside[0]) if inside.size else math.inf
                start[eye] = float(ecc[0])
            out.append(Acquisition(float(data.t[k]), start, frames))
        k = end
    return out


def coordination(data: RunData, release_s: float, window_s: float = 1.0) -> dict[str, float]:
    """After pan's release: the vibration transient and the pan–vergence coupling.

    Vibration is the RMS second difference of the pan angle per window (high-frequency
    motion); the transient lasts until it falls to 1.5× its level over the run's last
    quarter. Coupling is the correlation of pan velocity with the mean vergence velocity
    after the transient (negative: the eyes counter-rotate, VOR-like conjugate motion).
    """
    per = max(2, int(round(window_s / data.period)))
    pan = data.q["pan"]
    verg = (data.q["vergence_left"] + data.q["vergence_right"]) / 2
    jerk = np.abs(np.diff(pan, 2))
    starts = list(range(0, len(jerk) - per + 1, per))
    level = np.array([np.sqrt(np.nanmean(jerk[s:s + per] ** 2)) for s in starts])
    times = np.array([data.t[s + per // 2] for s in starts])
    after = times >= release_s
    final = level[times >= times[-1] - (times[-1] - release_s) / 4] if after.any() else level
    floor = float(np.nanmedian(final)) if final.size else math.nan
    settled = np.flatnonzero(after & (level <= 1.5 * floor))
    settle_s = float(times[settled[0]] - release_s) if settled.size else math.nan
    w = data.t >= release_s + (0.0 if math.isnan(settle_s) else settle_s)
    vp, vv = np.diff(pan)[w[1:]], np.diff(verg)[w[1:]]
    ok = ~(np.isnan(vp) | np.isnan(vv))
    corr = float(np.corrcoef(vp[ok], vv[ok])[0, 1]) if ok.sum() > 10 and np.std(vp[ok]) > 0 else math.nan
    pan_share = float(np.nanstd(vp) / (np.nanstd(vp) + np.nanstd(vv))) if ok.any() else math.nan
    span = int(round(5.0 / data.period))
    rel = np.flatnonzero(data.t[2:] >= release_s)
    early = jerk[rel[:span]] if rel.size else jerk[:0]
    late = jerk[rel[-span:]] if rel.size else jerk[:0]
    rms = lambda x: float(np.sqrt(np.nanmean(x**2))) if x.size else math.nan  # noqa: E731
    return {"transient_s": settle_s, "vibration_floor_rad": floor, "pan_vergence_correlation": corr,
            "vibration_first_5s_rad": rms(early), "vibration_last_5s_rad": rms(late),
            "vibration_decay_last_over_first": rms(late) / rms(early) if rms(early) else math.nan,
            "pan_share_of_motion": pan_share, "peak_vibration_rad": float(np.nanmax(level[after])) if after.any() else math.nan}


def jacobian(runs: list[RunData], joint: str = "vergence_right", eye: str = "right",
             lens: LensModel | None = None) -> dict[str, object]:
    """The image-to-motor map the head acts with, from its behaviour alone, against the truth.

    At each flash onset the target is still and the eye has not yet moved, so the
    displacement ``u = command − q`` the controller sends for the image error ``e`` is its
    working inverse of the image-to-joint map. The truth (scorer only) is the rotation
    that would centre the target, ``−horizontal``. Per band of |e|: the median of
    ``u / truth`` (1 = the map is exact), and the learned and true gains in rad per px.
    """
    lens = lens or LensModel()
    samples: list[tuple[float, float, float]] = []  # (|e| px, u rad, truth rad)
    for data in runs:
        for acq in acquisitions(data):
            k = int(np.searchsorted(data.t, acq.onset_s))
            if k >= data.frames or data.kind[joint][k] != "position" or not data.seen[eye][k]:
                continue
            e = data.error[eye][k, 0]
            u = data.command[joint][k] - data.q[joint][k]
            truth = -data.horizontal[eye][k]
            if abs(truth) >= math.radians(5.0) and not math.isnan(u):  # mostly horizontal jumps
                samples.append((abs(e), u, truth))
    bands = [(44.0, 140.0), (140.0, 240.0)]  # log-of-spherical zone, periphery
    out: dict[str, object] = {"samples": len(samples), "bands": []}
    ratios = []
    for lo, hi in bands:
        rows = [(e, u, tr) for e, u, tr in samples if lo <= e < hi]
        if not rows:
            continue
        r = np.array([u / tr for _, u, tr in rows])
        ratios.extend(r.tolist())
        out["bands"].append({  # type: ignore[union-attr]
            "error_px": [lo, hi], "samples": len(rows), "median_ratio": float(np.median(r)),
            "learned_rad_per_px": float(np.median([abs(u) / e for e, u, _ in rows])),
            "true_rad_per_px": float(np.median([abs(tr) / e for e, _, tr in rows])),
        })
    out["median_ratio"] = float(np.median(ratios)) if ratios else math.nan
    out["median_abs_error"] = float(np.median(np.abs(np.array(ratios) - 1))) if ratios else math.nan
    out["centre_true_rad_per_px"] = 1 / lens.f0
    return out
