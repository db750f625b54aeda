"""The reproduction's numbers and figures, each beside the paper's, from recordings alone."""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from .plan import Run
from .score import RunData, acquisitions, coordination, dominance_time, error_power, jacobian, residual_deg, rms_px

FRAME_MS = 1000 / 30


def jsonable(value: object) -> object:
    """The value with NaN and infinities as null, so the file is strict JSON."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    return value


def _median_frames(values: list[float]) -> float:
    finite = [v for v in values if math.isfinite(v)]
    return float(np.median(finite)) if finite else math.nan


def score_seed(runs: list[Run], data: Mapping[str, RunData]) -> dict[str, dict[str, float]]:
    """Every metric of one seed's runs."""
    by = {r.name: r for r in runs}
    m: dict[str, dict[str, float]] = {}
    fx, r = data["fixation"], by["fixation"]
    _, p_left = error_power(fx, "left")
    _, p_right = error_power(fx, "right")
    times, _ = error_power(fx, "right")
    w = times >= r.score_from_s
    m["fixation"] = {
        "dominance_time_s": dominance_time(fx, "vergence_right"),
        "variance_ratio_left_over_right": float(np.nanmean(p_left[w]) / np.nanmean(p_right[w])),
        "rms_px_left": rms_px(fx, ("left",), r.score_from_s),
        "rms_px_right": rms_px(fx, ("right",), r.score_from_s),
        "residual_max_deg_right": residual_deg(fx, "right", r.score_from_s)[0],
        "residual_rms_deg_right": residual_deg(fx, "right", r.score_from_s)[1],
        "residual_rms_deg_left": residual_deg(fx, "left", r.score_from_s)[1],
    }
    acq = acquisitions(data["saccades"])
    left = _median_frames([a.frames["left"] for a in acq])
    right = _median_frames([a.frames["right"] for a in acq])
    near20 = [a.frames["right"] for a in acq if 15 <= a.start_deg["right"] <= 25]
    m["saccades"] = {
        "flashes": float(len(acq)),
        "acquisition_frames_left_linear": left,
        "acquisition_frames_right_adaptive": right,
        "acquisition_ratio_linear_over_adaptive": left / right if right else math.nan,
        "saccade_20deg_frames": _median_frames(near20),
        "saccade_20deg_ms": _median_frames(near20) * FRAME_MS,
        "missed_share_right": float(np.mean([not math.isfinite(a.frames["right"]) for a in acq])) if acq else math.nan,
    }
    co = by["coordination"]
    release = co.joints["pan"].release_s or 0.0
    m["coordination"] = {**coordination(data["coordination"], release),
                         "rms_px_after_release": rms_px(data["coordination"], ("left", "right"), release)}
    table = {}
    for name, run in by.items():
        if run.experiment == "table":
            table[name.removeprefix("table_")] = rms_px(data[name], ("left", "right"), run.score_from_s)
    table["ratio_pan_off"] = table["panoff_neural"] / table["panoff_linear"]
    table["ratio_pan_on"] = table["panon_neural"] / table["panon_linear"]
    m["table"] = table
    jac = jacobian([data["saccades"]])
    m["jacobian"] = {"samples": float(jac["samples"]), "median_ratio_learned_over_true": jac["median_ratio"],
                     "median_relative_error": jac["median_abs_error"]}
    for band in jac["bands"]:  # type: ignore[union-attr]
        lo, hi = band["error_px"]
        m["jacobian"][f"ratio_{int(lo)}_{int(hi)}px"] = band["median_ratio"]
    of, op = by["oracle_fixation"], by["oracle_pendulum"]
    oracle_fix = rms_px(data["oracle_fixation"], ("left", "right"), of.score_from_s)
    oracle_pend = rms_px(data["oracle_pendulum"], ("left", "right"), op.score_from_s)
    m["oracle"] = {
        "fixation_rms_px": oracle_fix, "pendulum_rms_px": oracle_pend,
        "fixation_residual_rms_deg": residual_deg(data["oracle_fixation"], "right", of.score_from_s)[1],
        "learned_over_oracle_fixation": m["fixation"]["rms_px_right"] / oracle_fix,
        "learned_over_oracle_pendulum": table["panon_neural"] / oracle_pend,
    }
    vf, vp = by["velocity_fixation"], by["velocity_pendulum"]
    m["velocity"] = {
        "fixation_rms_px_left_linear": rms_px(data["velocity_fixation"], ("left",), vf.score_from_s),
        "fixation_rms_px_right_adaptive": rms_px(data["velocity_fixation"], ("right",), vf.score_from_s),
        "fixation_residual_rms_deg_right": residual_deg(data["velocity_fixation"], "right", vf.score_from_s)[1],
        "pendulum_rms_px_left_linear": rms_px(data["velocity_pendulum"], ("left",), vp.score_from_s),
        "pendulum_rms_px_right_adaptive": rms_px(data["velocity_pendulum"], ("right",), vp.score_from_s),
    }
    return m


def aggregate(per_seed: list[dict[str, dict[str, float]]]) -> dict[str, dict[str, dict[str, float]]]:
    """Median and range over seeds of every metric."""
    out: dict[str, dict[str, dict[str, float]]] = {}
    for section in per_seed[0]:
        out[section] = {}
        for name in per_seed[0][section]:
            values = np.array([s[section].get(name, math.nan) for s in per_seed], float)
            finite = values[np.isfinite(values)]
            out[section][name] = {
                "median": float(np.median(finite)) if finite.size else math.nan,
                "min": float(finite.min()) if finite.size else math.nan,
                "max": float(finite.max()) if finite.size else math.nan,
                "seeds": int(finite.size),
            }
    return out


# (section, metric, description, paper's value, goal, comparison: "le" | "ge" | None)
ROWS: list[tuple[str, str, str, str, float | None, str | None]] = [
    ("fixation", "dominance_time_s", "Fig 4: network dominant after (s)", "about 20", 10.0, "le"),
    ("fixation", "variance_ratio_left_over_right", "Fig 4: error variance, linear left / adaptive right", "significantly > 1", 1.0, "ge"),
    ("fixation", "residual_max_deg_right", "Fig 4: adaptive eye's residual error, max (deg)", "never above 2", 2.0, "le"),
    ("fixation", "residual_rms_deg_right", "Fig 4: adaptive eye's residual error, RMS (deg)", "—", 0.6, "le"),
    ("saccades", "acquisition_ratio_linear_over_adaptive", "Fig 5: acquisition time, linear / adaptive", "5", 5.0, "ge"),
    ("saccades", "saccade_20deg_frames", "Fig 5: frames for a 20° saccade (adaptive eye)", "3 (100 ms)", 2.0, "le"),
    ("saccades", "acquisition_frames_right_adaptive", "Fig 5: acquisition, adaptive eye (frames)", "3", None, None),
    ("saccades", "acquisition_frames_left_linear", "Fig 5: acquisition, linear eye (frames)", "15", None, None),
    ("coordination", "transient_s", "Fig 6: vibration transient after pan's release (s)", "a period of vibration", None, None),
    ("coordination", "vibration_decay_last_over_first", "Fig 6: pan vibration, last 5 s / first 5 s after release", "dies out", None, None),
    ("coordination", "pan_vergence_correlation", "Fig 6: pan vs vergence velocity correlation", "conjugate (VOR-like)", None, None),
    ("table", "panoff_linear", "Fig 7: std of visual error, pan not controlled, linear (px)", "80", None, None),
    ("table", "panoff_neural", "Fig 7: … pan not controlled, neural (px)", "22", None, None),
    ("table", "panon_linear", "Fig 7: … pan controlled, linear (px)", "50", None, None),
    ("table", "panon_neural", "Fig 7: … pan controlled, neural (px)", "13", None, None),
    ("table", "ratio_pan_off", "Fig 7: neural / linear, pan not controlled", "0.28", 0.28, "le"),
    ("table", "ratio_pan_on", "Fig 7: neural / linear, pan controlled", "0.26", 0.26, "le"),
    ("jacobian", "median_relative_error", "§3.5: extracted Jacobian, median relative error", "extractable", 0.10, "le"),
    ("oracle", "learned_over_oracle_fixation", "learned / oracle tracking error, fixation", "—", 1.5, "le"),
    ("oracle", "learned_over_oracle_pendulum", "learned / oracle tracking error, pendulum", "—", 1.5, "le"),
    ("velocity", "fixation_rms_px_right_adaptive", "velocity control: fixation, adaptive eye (px)", "similar to position", None, None),
    ("velocity", "pendulum_rms_px_right_adaptive", "velocity control: pendulum, adaptive eye (px)", "similar to position", None, None),
]


def _fmt(value: float) -> str:
    if not math.isfinite(value):
        return "n/a"
    return f"{value:.3g}" if abs(value) < 1000 else f"{value:.0f}"


def markdown(summary: dict, meta: dict, memory_section: str = "") -> str:
    lines = [
        "# escher reproduction report", "",
        f"{meta['seeds']} seed(s){' (quick)' if meta['quick'] else ''}; "
        f"{meta['runs']} gaze runs{' and 3 memory runs per seed' if meta.get('memory') else ''} through the real multi-process stack (lockstep, 30 Hz, 50 ms delay); "
        f"{meta['wall_s']:.0f} s of wall time, {meta['sim_s']:.0f} s simulated.",
        "Every number is the median over seeds, with its range; each is recomputed from the runs' "
        "recordings by `escher analyze`.", "",
        "| figure | paper | goal | escher | met |", "|---|---|---|---|---|",
    ]
    for section, name, label, paper, goal, cmp in ROWS:
        stat = summary.get(section, {}).get(name)
        if stat is None:
            continue
        med = stat["median"]
        spread = f" [{_fmt(stat['min'])}–{_fmt(stat['max'])}]" if stat["seeds"] > 1 else ""
        if cmp is None or goal is None:
            met = "—"
        elif not math.isfinite(med):
            met = "no"
        else:
            met = "yes" if (med <= goal if cmp == "le" else med >= goal) else "**no**"
        goal_text = "—" if goal is None else ("≤ " if cmp == "le" else "≥ ") + _fmt(goal)
        lines.append(f"| {label} | {paper} | {goal_text} | {_fmt(med)}{spread} | {met} |")
    if memory_section:
        lines += ["", memory_section]
    lines += ["", "## Figures", ""]
    for fig in meta.get("figures", []):
        lines.append(f"![{fig}]({fig})")
        lines.append("")
    lines += ["## All metrics", "", "```json", json.dumps(summary, indent=1), "```", ""]
    return "\n".join(lines)


def figures(runs: list[Run], data: Mapping[str, RunData], out: Path) -> list[str]:
    """The paper's figures, from the first seed's runs."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    by = {r.name: r for r in runs}
    names = []

    fx = data["fixation"]
    fig, ax = plt.subplots(figsize=(7, 3.5))
    for eye, style in (("left", "--"), ("right", "-")):
        times, power = error_power(fx, eye)
        ax.semilogy(times, power, style, label=f"{eye} ({'linear' if eye == 'left' else 'adaptive'})")
    ax2 = ax.twinx()
    ax2.plot(fx.t, fx.dominance["vergence_right"], color="grey", lw=0.8, label="right: network share")
    ax2.set_ylim(0, 1)
    ax2.set_ylabel("network dominance")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("visual error, mean ex²+ey² (px²)")
    ax.set_title("Fig 4: fixation, linear left eye vs adaptive right eye")
    ax.legend(loc="upper right")
    names.append(_save(fig, out / "fig4_fixation.png"))

    sc = data["saccades"]
    fig, ax = plt.subplots(figsize=(7, 3.5))
    for eye, style in (("left", "--"), ("right", "-")):
        traces = []
        for acq in acquisitions(sc):
            k = int(np.searchsorted(sc.t, acq.onset_s))
            trace = sc.ecc[eye][k:k + 30]
            if trace.size == 30:
                traces.append(trace)
        if traces:
            ax.plot(np.arange(30) * FRAME_MS, np.nanmedian(traces, axis=0), style, label=eye)
    ax.axhline(2.5, color="grey", lw=0.6)
    ax.set_xlabel("time after the object appears (ms)")
    ax.set_ylabel("angular error (deg), median")
    ax.set_title("Fig 5: acquisition of peripheral objects")
    ax.legend()
    names.append(_save(fig, out / "fig5_saccades.png"))

    co = data["coordination"]
    release = by["coordination"].joints["pan"].release_s or 0.0
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(7, 5), sharex=True)
    vel = lambda q: np.gradient(q, co.t)  # noqa: E731
    a1.plot(co.t, np.degrees(vel(co.q["pan"])), label="pan")
    a1.plot(co.t, np.degrees(vel((co.q["vergence_left"] + co.q["vergence_right"]) / 2)), label="mean vergence")
    a1.axvline(release, color="k", lw=0.8)
    a1.set_ylabel("velocity (deg/s)")
    a1.legend(loc="upper right")
    a1.set_title("Fig 6: pan released at the line: vibration, then conjugate coordination")
    a2.plot(co.t, co.ecc["left"], lw=0.8, label="left")
    a2.plot(co.t, co.ecc["right"], lw=0.8, label="right")
    a2.axvline(release, color="k", lw=0.8)
    a2.set_ylabel("angular error (deg)")
    a2.set_xlabel("time (s)")
    names.append(_save(fig, out / "fig6_coordination.png"))
    return names


def table_figure(summary: dict, out: Path) -> str:
    import matplotlib.pyplot as plt

    cells = ["panoff_linear", "panoff_neural", "panon_linear", "panon_neural"]
    paper = [80, 22, 50, 13]
    ours = [summary["table"][c]["median"] for c in cells]
    fig, ax = plt.subplots(figsize=(6, 3.2))
    x = np.arange(4)
    ax.bar(x - 0.2, paper, 0.4, label="paper")
    ax.bar(x + 0.2, ours, 0.4, label="escher")
    ax.set_xticks(x, ["pan off\nlinear", "pan off\nneural", "pan on\nlinear", "pan on\nneural"])
    ax.set_ylabel("std of visual error (px)")
    ax.set_title("Fig 7: tracking a pendulum")
    ax.legend()
    return _save(fig, out / "fig7_table.png")


def _save(fig, path: Path) -> str:
    import matplotlib.pyplot as plt

    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path.name
