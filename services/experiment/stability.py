"""The long-term stability experiment (paper §3.6, §4), behind ``escher stability``.

Its phases are a file, ``stability.yaml`` beside this module: (a) the repertoire of
gestures, tracked while the memory learns it, and its end (``a_end``, a probe draw of the
repertoire), (b) a discontinuity regime, (c) the repertoire again: the same draw as
``a_end``, gesture for gesture. Each phase is one run through the real stack that
resumes the controllers' weights (and the memory's map) the phase before left. The same
runs are made with the memory (in each phase the mode the file gives) and without it.
Scored: the tracking error over (c) against ``a_end``, per arm, and the error gesture by
gesture through (c); and how the adaptive joints spent (b): the share of its frames on
which they played a memory prototype, and on which they learned.

It is not part of ``escher reproduce``'s plan (so the committed report's plan is that
code's); ``escher stability`` runs it and writes ``stability.json``.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING, Literal

import numpy as np
import yaml
from pydantic import BaseModel, ConfigDict, Field

from escher.services.plant.stimuli import Scenario

from .memory_plan import MemoryRun
from .plan import ADAPTIVE, HELD, Run, _joints

if TYPE_CHECKING:
    from .jobs import Job

PHASES_FILE = Path(__file__).with_name("stability.yaml")
ARMS = ("memory", "none")
ACQUIRE_S = 0.3  # re-acquisition at a gesture's start, left out of its tracking error


class Phase(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    name: str
    duration_s: float = Field(gt=0)
    quick_s: float = Field(gt=0)
    seed_offset: int = 0
    memory: Literal["learn", "recall", "full"] = "full"
    stimulus: dict


def phases(path: Path = PHASES_FILE) -> list[Phase]:
    doc = yaml.safe_load(Path(path).read_text())
    return [Phase.model_validate(p) for p in doc["phases"]]


def stability_plan(seed: int, quick: bool = False, path: Path = PHASES_FILE) -> dict[str, list[MemoryRun]]:
    """Per arm (``memory``, ``none``), the phases' runs in order; each resumes the one before."""
    joints = _joints(HELD, ADAPTIVE, ADAPTIVE, ADAPTIVE)
    out: dict[str, list[MemoryRun]] = {}
    for arm in ARMS:
        runs, before = [], None
        for ph in phases(path):
            duration = ph.quick_s if quick else ph.duration_s
            scenario = Scenario.model_validate({"name": f"stability_{ph.name}", "seed": seed + ph.seed_offset,
                                                "duration_s": duration + 1, "stimulus": ph.stimulus})
            name = f"stability_{arm}_{ph.name}"
            run = Run(name=name, experiment="memory", scenario=scenario, duration_s=duration, joints=joints,
                      resume_from=before)
            runs.append(MemoryRun(run=run, memory=ph.memory if arm == "memory" else None,
                                  resume_memory_from=before if arm == "memory" and before else None))
            before = name
        out[arm] = runs
    return out


def stability_jobs(out: Path, seed: int, quick: bool) -> list[Job]:
    """The runs of one seed, both arms, as :class:`.jobs.Job`: each phase after the one it
    resumes, so the two arms can go side by side (``escher stability --jobs``)."""
    from .memory_stack import memory_jobs

    return [job for runs in stability_plan(seed, quick).values() for job in memory_jobs(out, seed, runs)]


def gesture_errors(data) -> list[float]:
    """RMS tracking error (px, both eyes, frames seen) of each gesture, its first
    ``ACQUIRE_S`` left out."""
    from .memory_score import _segments

    skip = int(round(ACQUIRE_S / data.period))
    out = []
    for start, end, _ in _segments(data):
        sq = [np.nansum(data.error[e][start + skip:end + 1] ** 2, axis=1)[data.seen[e][start + skip:end + 1]]
              for e in ("left", "right")]
        both = np.concatenate(sq)
        out.append(float(np.sqrt(np.mean(both))) if both.size else math.nan)
    return out


def _rms(values: list[float]) -> float:
    v = np.array([x for x in values if math.isfinite(x)])
    return float(np.sqrt(np.mean(v ** 2))) if v.size else math.nan


def score_arm(a_end, c) -> dict[str, object]:
    """Error in (c) against the end of (a) (``a_end``: the same gestures as (c))."""
    end_a, ec = gesture_errors(a_end), gesture_errors(c)
    first_c = ec[: max(1, len(ec) // 3)]
    return {"curve_a_end": end_a, "gestures_a_end": len(end_a), "gestures_c": len(ec), "rms_end_of_a": _rms(end_a),
            "rms_c": _rms(ec),
            "c_over_end_of_a": _rms(ec) / _rms(end_a) if _rms(end_a) > 0 else math.nan,
            "first_third_of_c_over_end_of_a": _rms(first_c) / _rms(end_a) if _rms(end_a) > 0 else math.nan,
            "curve_c": ec}


def phase_use(path: Path, joints: tuple[str, ...] = ("tilt", "vergence_left", "vergence_right")) -> dict[str, float]:
    """How the joints spent a run: the share of their frames in mode ``playback`` (a memory
    prototype drove them, learning gated) and the share on which they learned."""
    from escher.schemas.codec import decode_any
    from escher.schemas.messages import FelDiagnostics
    from escher.services.recorder.read import Report, read_messages

    played = learned = frames = 0
    for rec in read_messages(Path(path), Report(Path(path))):
        if not rec.key.endswith("/diagnostics"):
            continue
        m = decode_any(rec.payload)
        if isinstance(m, FelDiagnostics) and m.joint in joints:
            frames += 1
            played += m.mode == "playback"
            learned += m.learning
    return {"playback_share": played / frames if frames else math.nan,
            "learning_share": learned / frames if frames else math.nan}


def score_stability(out: Path, seed: int) -> dict:
    from .memory_score import load

    result = {}
    for arm in ARMS:
        a = load(out / f"seed{seed}" / f"stability_{arm}_a_end" / "run.mcap")
        c = load(out / f"seed{seed}" / f"stability_{arm}_c" / "run.mcap")
        b = phase_use(out / f"seed{seed}" / f"stability_{arm}_b" / "run.mcap")
        result[arm] = {**score_arm(a, c), **{f"b_{k}": v for k, v in b.items()}}
    return result


def markdown(results: dict[str, dict], quick: bool) -> str:
    """The experiment's table: per seed and arm, the error in (c) against the end of (a)."""
    lines = ["## Long-term stability (§3.6, §4)" + (" (quick: indicative)" if quick else ""), "",
             "Phases (`services/experiment/stability.yaml`): (a) the repertoire, its end a probe draw; (b) a "
             "still target; (c) the probe draw again. Tracking error (RMS px, both eyes, each gesture's first "
             f"{ACQUIRE_S} s left out). Goal: (c) / end of (a) ≤ 1.1 with the memory, ≥ 1.3 without.", "",
             "| seed | arm | end of (a), px | (c), px | (c) / end of (a) | first third of (c) / end of (a) "
             "| (b) under a prototype | (b) learning |",
             "|---|---|---|---|---|---|---|---|"]
    for seed, arms in results.items():
        for arm, r in arms.items():
            use = " | ".join(f"{r[k]:.0%}" if math.isfinite(r.get(k, math.nan)) else "—"
                             for k in ("b_playback_share", "b_learning_share"))
            lines.append(f"| {seed} | {arm} | {r['rms_end_of_a']:.1f} | {r['rms_c']:.1f} | "
                         f"{r['c_over_end_of_a']:.2f} | {r['first_third_of_c_over_end_of_a']:.2f} | {use} |")
    return "\n".join(lines) + "\n"


def figure(results: dict[str, dict], path: Path) -> str:
    """The learning curve: each gesture's error through the end of (a) and through (c)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(results), figsize=(5.5 * len(results), 3.6), squeeze=False)
    for ax, (seed, arms) in zip(axes[0], results.items(), strict=True):
        for arm, colour in zip(ARMS, ("tab:red", "tab:blue"), strict=True):
            r = arms[arm]
            n = len(r["curve_a_end"])
            ax.plot(range(n), r["curve_a_end"], color=colour, alpha=0.4, ls="--", label=f"end of (a), {arm}")
            ax.plot(range(n + 1, n + 1 + len(r["curve_c"])), r["curve_c"], color=colour, label=f"(c), {arm}")
        ax.set_title(f"seed {seed}: the same gestures before and after (b)")
        ax.set_xlabel("gesture")
        ax.set_ylabel("tracking error (RMS px)")
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path.name
