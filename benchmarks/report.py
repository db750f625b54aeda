"""docs/BENCHMARKS.md from results.json: the figures against their goals, and the machine.

The table and the machine section are generated; the analysis (what bounds a missed goal,
what would lift it, where the time goes) is the hand-written text of
``benchmarks/analysis.md``, included as it is, so regenerating never loses it.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
ANALYSIS = HERE / "analysis.md"


def _value(fig: dict[str, Any]) -> str:
    if fig["value"] is None:
        return f"not measured: {fig.get('not_measured', '')}"
    v = fig["value"]
    text = f"{v:.3g}" if isinstance(v, float) else str(v)
    return f"{text} {fig['unit']}".strip()


def _met(fig: dict[str, Any]) -> str:
    if fig["met"] is None:
        return "–"
    return "yes" if fig["met"] else "**no**"


def _details(doc: dict[str, Any]) -> list[str]:
    f, r = doc["figures"], doc["results"]
    lines = []
    if f["scaling_image_size"]["value"] is not None:
        s = f["scaling_image_size"]
        lines.append("| image size | render ms | vision ms | total ms |")
        lines.append("|---|---|---|---|")
        for k in s["total_ms"]:
            lines.append(f"| {k} px | {s['render_ms'][k]} | {s['vision_ms'][k]} | {s['total_ms'][k]} |")
        lines.append("")
    if f["scaling_hidden_units"]["value"] is not None:
        s = f["scaling_hidden_units"]["step_ms"]
        lines.append("| hidden units | " + " | ".join(s) + " |")
        lines.append("|---" * (len(s) + 1) + "|")
        lines.append("| step ms | " + " | ".join(f"{v:.4f}" for v in s.values()) + " |")
        lines.append("")
    h = f["scaling_heads"]
    if h.get("per_head"):
        lines.append("| heads on one router | " + " | ".join(h["per_head"]) + " |")
        lines.append("|---" * (len(h["per_head"]) + 1) + "|")
        lines.append("| sim s / wall s per head | " + " | ".join(str(v) for v in h["per_head"].values()) + " |")
        if h.get("aggregate"):
            agg = h["aggregate"]
            lines.append("| aggregate | " + " | ".join(str(agg.get(k, "–")) for k in h["per_head"]) + " |")
        lines.append("")
        if h.get("note"):
            lines.append(f"({h['note']}.)")
            lines.append("")
    lines += _realtime_heads(r.get("realtime_heads"))
    ls = r.get("lockstep")
    if ls:
        cpu = ls["runs"][len(ls["runs"]) // 2]["cpu_ms_per_frame"]
        lines.append("CPU per lockstep frame, each process of the loop (ms, from /proc; a run near the median):")
        lines.append("")
        lines.append("| " + " | ".join(cpu) + " |")
        lines.append("|---" * len(cpu) + "|")
        lines.append("| " + " | ".join(str(v) for v in cpu.values()) + " |")
        lines.append("")
        lines.append(f"Wall time per frame: {ls['runs'][len(ls['runs']) // 2]['wall_ms_per_frame']} ms; "
                     f"runs: {', '.join(str(x['sim_per_wall']) for x in ls['runs'])} sim s per wall s.")
        lines.append("")
        for name, var in ls.get("variants", {}).items():
            env = ", ".join(f"{k}={v}" for k, v in var["env"].items())
            cpu = var["runs"][len(var["runs"]) // 2]["cpu_ms_per_frame"]
            lines.append(f"Variant `{name}` ({env}, every process; runs interleaved with the default): "
                         f"{var['median']:.2f} sim s per wall s, {var['ratio_to_default']:.2f}x the default; "
                         f"runs {', '.join(str(x['sim_per_wall']) for x in var['runs'])}; CPU per frame: plant "
                         f"{cpu.get('plant')} ms, total {cpu.get('total')} ms.")
            lines.append("")
    fl = r.get("floor")
    if fl and fl["runs"][0].get("cpu_ms_per_frame"):
        cpu = fl["runs"][0]["cpu_ms_per_frame"]
        lines.append("CPU per frame of the messaging floor (stand-ins, no computation):")
        lines.append("")
        lines.append("| " + " | ".join(cpu) + " |")
        lines.append("|---" * len(cpu) + "|")
        lines.append("| " + " | ".join(str(v) for v in cpu.values()) + " |")
        lines.append("")
    rt = r.get("realtime")
    if rt:
        lines.append(
            f"Realtime run: {rt['frames_published']} frames, {rt['late_frames']} late by the plant's count, "
            f"{rt.get('late_frames_observed')} by the observer's; "
            f"{rt['frames_without_all_commands']} frames without all four commands heard; inter-frame gap p50 "
            f"{rt['gap_ms_p50']:.2f} ms, p99 {rt['gap_ms_p99']:.2f} ms, max {rt['gap_ms_max']:.2f} ms. Latency split "
            f"(p50 / p99): capture → both eyes' observations {rt['capture_to_observations_ms_p50']:.2f} / "
            f"{rt['capture_to_observations_ms_p99']:.2f} ms, observations → last command "
            f"{rt['observations_to_command_ms_p50']:.2f} / {rt['observations_to_command_ms_p99']:.2f} ms.")
        lines.append("")
    pf = r.get("plant_frame")
    if pf:
        lines.append(f"Plant frame in one process (1 OpenCV thread): {pf['frame_ms']:.2f} ms, of which both eyes' "
                     f"rendering {pf['render_ms']:.2f} ms, "
                     f"physics + truth + messages {pf['physics_truth_messages_ms']:.2f} ms, "
                     f"encoding {pf['encode_ms']:.3f} ms.")
        lines.append("")
    return lines


def _realtime_heads(rh: dict[str, Any] | None) -> list[str]:
    """Per head count: each head's rate, late share and answered share, and the machine."""
    if not rh:
        return []
    c = rh["criterion"]
    load = rh["load_average_start"]
    lines = [
        f"**Several heads in realtime** (measured {rh.get('date', '?')}, {rh['duration_s']:g} s per count; a head "
        f"holds when, in the window in which every head runs, at most {c['late_pct_max']:g} % of its frames are "
        f"late, they come at {c['min_hz']:g} Hz or more and at least {c['answered_pct_min']:g} % are answered by "
        f"all four controllers). Load average at the start: {', '.join(f'{x:.2f}' for x in load)}."
        + (" The machine was busy when it started, so the count is pessimistic." if load[0] >= 1.0 else ""),
        "",
        ("| heads | held | per head: Hz / % late / % answered | load (1 min) at start | busy cores "
         "| the heads' cores | others' cores (at most) | stolen |"),
        "|---|---|---|---|---|---|---|---|",
    ]
    for n, run in rh["runs"].items():
        per = "; ".join(f"{s['frame_rate_hz']:.2f} / {s['late_share_pct']:g} / {s['answered_pct']:g}"
                        for s in run["heads"].values())
        lines.append(f"| {n} | {'yes' if run['held'] else '**no**'} | {per} | {run['load_average_start'][0]:.2f} | "
                     f"{run['machine_busy_cores']} | {run.get('own_cores', '–')} | "
                     f"{run['others_busy_cores_at_most']} | "
                     f"{run['stolen_cores']} |")
    lines.append("")
    held = f"heads held in realtime: {rh['held']}"
    if rh["capped"]:
        held += f" (every count up to the cap of {rh['max_heads']} held; more may)"
    lines += [held + ".", ""]
    return lines


def _profile(doc: dict[str, Any]) -> list[str]:
    p = doc["results"].get("profile")
    if not p:
        return []
    lines = [f"cProfile over {p['frames']} frames ({p['note']}):", ""]
    for part in ("plant", "vision"):
        lines.append(f"**{part}** ({p[part]['profiled_ms_per_frame']} ms a frame under the profiler)")
        lines.append("")
        lines.append("| function | calls/frame | own ms/frame | share |")
        lines.append("|---|---|---|---|")
        for row in p[part]["top"][:10]:
            lines.append(f"| `{row['function']}` | {row['calls_per_frame']} | {row['own_ms_per_frame']} | "
                         f"{row['share_pct']} % |")
        lines.append("")
    return lines


def render(doc: dict[str, Any]) -> str:
    m = doc["machine"]
    out = [
        "# Benchmarks",
        "",
        ("Generated by `escher bench` (`python -m escher.benchmarks`) from `benchmarks/results.json`; "
         "do not edit the tables by hand (the analysis comes from `benchmarks/analysis.md`). "
         "Timings are medians over repetitions; every ratio is measured within one run. "
         "No benchmark is a timed test: the test suite only runs `escher bench --quick`."),
        "",
        (f"Run {doc['date']}{' with --quick (short runs: indicative only)' if doc['quick'] else ''}, "
         f"{doc['total_seconds']} s in all."),
        "",
        "## Machine",
        "",
        f"- CPU: {m['cpu_model']}, {m['cores']} cores ({m['usable_cores']} usable), {m['memory_gb']} GB",
        (f"- {m['os']}; Python {m['python']}, numpy {m['numpy']}, OpenCV {m['opencv']}, "
         f"eclipse-zenoh {m['zenoh']}, pydantic {m['pydantic']}, pybullet {m['pybullet']}"),
        (f"- load average (1, 5, 15 min) at start {', '.join(f'{x:.2f}' for x in m['load_average_start'])}, "
         f"at end {', '.join(f'{x:.2f}' for x in m.get('load_average_end', []))}"),
        f"- OPENBLAS_CORETYPE={m['openblas_coretype']}; git {m['git_commit']}"
        f"{' (with local changes)' if m['git_dirty'] else ''}",
        *[f"- `{name}` measured separately (--merge): {x['date']}, load average at start "
          f"{', '.join(f'{v:.2f}' for v in x['load_average_start'])}, at end "
          f"{', '.join(f'{v:.2f}' for v in x['load_average_end'])}; git {x['git_commit']}"
          f"{' (with local changes)' if x['git_dirty'] else ''}" for name, x in doc.get("merged", {}).items()],
        "",
        "## Figures",
        "",
        "| figure | ESCHeR | goal | measured | met? |",
        "|---|---|---|---|---|",
    ]
    for fig in doc["figures"].values():
        out.append(f"| {fig['figure']} | {fig['escher']} | {fig['goal']} | {_value(fig)} | {_met(fig)} |")
    out += ["", "## Details", ""] + _details(doc)
    if doc["errors"]:
        out += ["Failed benchmarks:", ""] + [f"- {k}: {v}" for k, v in doc["errors"].items()] + [""]
    out += ["## Profile", ""] + _profile(doc)
    if ANALYSIS.is_file():
        out += [ANALYSIS.read_text().rstrip(), ""]
    return "\n".join(out)


def write(doc: dict[str, Any], path: Path) -> None:
    path.write_text(render(doc))


def main(results: Path, out: Path) -> None:
    write(json.loads(results.read_text()), out)
