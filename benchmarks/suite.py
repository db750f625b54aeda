"""The benchmark suite: run every benchmark in turn, collect the figures against the goals.

``run(quick=…, only=…)`` returns the results document written to ``results.json``:
the machine, the raw measurements of each benchmark, and ``figures``, one entry per
figure of issue 9 with ESCHeR's figure, the goal, the measured value (or an explicit
``not_measured`` reason) and whether the goal is met. Benchmarks run one at a time,
never two at once: the machine has two cores.
"""

from __future__ import annotations

import datetime as _dt
import importlib.metadata as _md
import os
import platform
import subprocess
import time
import traceback
from collections.abc import Callable
from pathlib import Path
from typing import Any

from . import hosts, loop, stages

# name -> (quick settings, full settings)
PLAN: dict[str, tuple[dict[str, Any] | None, dict[str, Any]]] = {
    "lockstep": ({"duration": 10.0, "repeats": 1},
                 {"duration": 30.0, "repeats": 3, "variants": {"opencv_1_thread": {"OPENCV_FOR_THREADS_NUM": "1"}}}),
    "floor": ({"frames": 300, "repeats": 1}, {"frames": 900, "repeats": 3}),
    "realtime": ({"duration": 10.0}, {"duration": 300.0}),
    "heads": ({"counts": [2], "duration": 8.0}, {"counts": [1, 2, 3], "duration": 20.0}),
    "realtime_heads": ({"max_heads": 2, "duration": 6.0}, {"max_heads": 8, "duration": 30.0}),
    "image_vision": ({"frames": 60}, {"frames": 300}),
    "image_size": ({"frames": 20}, {"frames": 100}),
    "controller": ({"repeats": 15}, {"repeats": 60}),
    "plant_frame": ({"frames": 60}, {"frames": 300}),
    "codec": ({"repeats": 10}, {"repeats": 30}),
    "memory": ({"repeats": 10}, {"repeats": 40}),
    "profile": ({"frames": 30}, {"frames": 200}),
    "crossing_hosts": (None, {"frames": 450, "repeats": 3}),  # None: not run in --quick
}
NAMES = tuple(PLAN)


def _version(dist: str) -> str | None:
    try:
        return _md.version(dist)
    except _md.PackageNotFoundError:
        return None


def machine() -> dict[str, Any]:
    """What the numbers were measured on."""
    model = None
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    try:
        mem_kb = int(next(line.split()[1] for line in Path("/proc/meminfo").read_text().splitlines()
                          if line.startswith("MemTotal")))
    except (OSError, StopIteration, ValueError):
        mem_kb = None
    import cv2
    import numpy

    repo = Path(__file__).resolve().parent.parent
    try:
        commit = subprocess.run(["git", "-C", str(repo), "rev-parse", "--short", "HEAD"], capture_output=True,
                                text=True, timeout=5, check=False).stdout.strip() or None
        dirty = bool(subprocess.run(["git", "-C", str(repo), "status", "--porcelain"], capture_output=True,
                                    text=True, timeout=5, check=False).stdout.strip())
    except (OSError, subprocess.SubprocessError):
        commit, dirty = None, None
    return {
        "cpu_model": model, "cores": os.cpu_count(), "usable_cores": len(os.sched_getaffinity(0)),
        "memory_gb": round(mem_kb / 1024 / 1024, 1) if mem_kb else None,
        "os": platform.platform(), "python": platform.python_version(),
        "numpy": numpy.__version__, "opencv": cv2.__version__, "zenoh": _version("eclipse-zenoh"),
        "pydantic": _version("pydantic"), "pybullet": _version("pybullet"),
        "openblas_coretype": os.environ.get("OPENBLAS_CORETYPE"),
        "load_average_start": list(os.getloadavg()),
        "git_commit": commit, "git_dirty": dirty,
    }


def _runners() -> dict[str, Callable[..., Any]]:
    def image_vision(frames: int) -> dict:
        return stages.with_threads(1, lambda: stages.image_and_vision(frames)[480])

    def image_size(frames: int) -> dict:
        out = stages.with_threads(1, lambda: stages.image_and_vision(frames, (240, 480, 960)))
        return {str(k): v for k, v in out.items()}

    def controller(repeats: int) -> dict:
        return {str(k): v for k, v in stages.controller_step((6, 12, 24, 48), repeats).items()}

    return {
        "lockstep": loop.lockstep, "floor": loop.floor, "realtime": loop.realtime, "heads": loop.heads,
        "realtime_heads": loop.realtime_heads,
        "image_vision": image_vision, "image_size": image_size, "controller": controller,
        "plant_frame": lambda frames: stages.with_threads(1, lambda: stages.plant_frame(frames)),
        "profile": lambda frames: stages.with_threads(1, lambda: stages.profile(frames)),
        "codec": stages.codec,
        "memory": stages.memory,
        "crossing_hosts": hosts.crossing_hosts,
    }


def run(quick: bool = False, only: list[str] | None = None, log: Callable[[str], None] = print) -> dict[str, Any]:
    """Run the benchmarks (all, or ``only`` those), one after the other; never raises for
    one benchmark's failure (it is recorded, with its reason, and the figure says so)."""
    unknown = sorted(set(only or ()) - set(NAMES))
    if unknown:
        raise ValueError(f"unknown benchmarks {unknown}; known: {list(NAMES)}")
    started = time.monotonic()
    doc: dict[str, Any] = {
        "schema": "escher.BenchmarkResults", "version": 1, "quick": quick,
        "date": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        "machine": machine(), "settings": {}, "results": {}, "errors": {}, "seconds": {},
    }
    runners = _runners()
    for name in NAMES:
        if only and name not in only:
            continue
        settings = PLAN[name][0 if quick else 1]
        if settings is None:
            doc["skipped"] = {**doc.get("skipped", {}), name: "not run in --quick"}
            continue
        doc["settings"][name] = settings
        log(f"bench {name} {settings} ...")
        t0 = time.monotonic()
        try:
            doc["results"][name] = runners[name](**settings)
        except stages.NotBuilt as exc:
            doc["not_built"] = {**doc.get("not_built", {}), name: str(exc)}
            log(f"bench {name}: {exc}")
        except Exception as exc:  # noqa: BLE001 - a failed benchmark is reported, not fatal to the others
            doc["errors"][name] = f"{type(exc).__name__}: {exc}"
            log(traceback.format_exc())
        doc["seconds"][name] = round(time.monotonic() - t0, 1)
        log(f"bench {name}: {doc['seconds'][name]} s")
    doc["machine"]["load_average_end"] = list(os.getloadavg())
    doc["total_seconds"] = round(time.monotonic() - started, 1)
    doc["figures"] = figures(doc)
    return doc


def merge(old: dict[str, Any], new: dict[str, Any]) -> dict[str, Any]:
    """``old`` with the benchmarks run in ``new`` replaced by their new results.

    The machine section stays the old run's; each benchmark merged in is listed under
    ``merged`` with its own date, load average and commit, so the report can say so."""
    if old.get("quick") != new["quick"]:
        raise ValueError(f"cannot merge a quick={new['quick']} run into a quick={old.get('quick')} results file")
    doc = {**old, "results": dict(old["results"]), "settings": dict(old["settings"]),
           "errors": dict(old["errors"]), "seconds": dict(old["seconds"]), "merged": dict(old.get("merged", {}))}
    for name in new["seconds"]:
        for part in ("results", "settings", "errors"):
            doc[part].pop(name, None)
            if name in new[part]:
                doc[part][name] = new[part][name]
        doc["seconds"][name] = new["seconds"][name]
        m = new["machine"]
        doc["merged"][name] = {"date": new["date"], "load_average_start": m["load_average_start"],
                               "load_average_end": m["load_average_end"], "git_commit": m["git_commit"],
                               "git_dirty": m["git_dirty"]}
    doc["figures"] = figures(doc)
    return doc


# ---------------------------------------------------------------------------- figures


def _fig(name: str, escher: str, goal: str, value: float | None, unit: str, met: bool | None,
         reason: str | None = None, **extra: Any) -> dict[str, Any]:
    out: dict[str, Any] = {"figure": name, "escher": escher, "goal": goal, "value": value, "unit": unit, "met": met}
    if value is None:
        out["not_measured"] = reason or "not measured"
        out["met"] = None
    out.update(extra)
    return out


def _tracked(path: str) -> bool | None:
    """Whether ``path`` is committed (a figure of uncommitted code is provisional)."""
    repo = Path(__file__).resolve().parent.parent
    try:
        return subprocess.run(["git", "-C", str(repo), "ls-files", "--error-unmatch", path],
                              capture_output=True, timeout=5, check=False).returncode == 0
    except (OSError, subprocess.SubprocessError):
        return None


def _why(doc: dict[str, Any], name: str) -> str:
    if name in doc["errors"]:
        return f"benchmark failed: {doc['errors'][name]}"
    return f"not run (--only excluded {name!r})"


def figures(doc: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """Every figure of issue 9, measured or with the reason it is not."""
    r, quick = doc["results"], doc["quick"]
    f: dict[str, dict[str, Any]] = {}

    ls = r.get("lockstep")
    v = round(ls["median"], 2) if ls else None
    f["lockstep_speed"] = _fig("lockstep: simulated s per wall s, full loop (router, plant, vision, 4 fel)",
                               "1 (hardware, real time)", ">= 5 (aim 10)", v, "x", v is not None and v >= 5,
                               _why(doc, "lockstep"), aim_met=v is not None and v >= 10)
    fl = r.get("floor")
    f["messaging_floor"] = _fig("lockstep messaging floor: same 7-process traffic, no computation",
                                "-", "reported (NOTES.md: ~2 ms a frame, ~16x)",
                                round(fl["ms_per_frame"], 2) if fl else None, "ms/frame", None,
                                _why(doc, "floor"), sim_per_wall=round(fl["median"], 2) if fl else None)
    rt = r.get("realtime")
    dur = doc["settings"].get("realtime", {}).get("duration")
    short = f" ({dur:.0f} s run{', --quick' if quick else ''})" if dur else ""
    hz = round(rt["frame_rate_hz"], 3) if rt else None
    f["realtime_rate"] = _fig("realtime: frame rate held" + short, "30 Hz", "30 Hz", hz, "Hz",
                              hz is not None and abs(hz - 30.0) < 0.3, _why(doc, "realtime"))
    late = rt["late_share_pct"] if rt else None
    source = "the plant's count"
    if rt and late is None and rt.get("late_share_observed_pct") is not None:
        late, source = rt["late_share_observed_pct"], "the observer's count (the plant's log line was missing)"
    f["realtime_late"] = _fig("realtime: late frames" + short, "-", "< 0.5 %",
                              round(late, 3) if late is not None else None, "%",
                              late is not None and late < 0.5,
                              _why(doc, "realtime") if not rt else "the plant's log gave no count", source=source,
                              observed_pct=round(rt["late_share_observed_pct"], 3)
                              if rt and rt.get("late_share_observed_pct") is not None else None)
    for q, goal in (("p50", 2.0), ("p99", 10.0)):
        val = rt.get(f"latency_ms_{q}") if rt else None
        f[f"latency_{q}"] = _fig(f"frame capture to command at the plant, {q}, delay excluded" + short,
                                 "50 ms", f"< {goal:g} ms", round(val, 2) if val is not None else None, "ms",
                                 val is not None and val < goal, _why(doc, "realtime") if not rt else
                                 "no frame had all four commands")
    iv = r.get("image_vision")
    v = round(iv["total_ms"], 2) if iv else None
    f["image_and_vision"] = _fig("both eyes' image formation + vision, per frame (480 px, 1 thread, CPU time)",
                                 "(dedicated pipeline hardware)", "< 5 ms", v, "ms", v is not None and v < 5,
                                 _why(doc, "image_vision"),
                                 render_ms=round(iv["render_ms"], 2) if iv else None,
                                 vision_ms=round(iv["vision_ms"], 2) if iv else None,
                                 wall_ms=round(iv["wall_total_ms"], 2) if iv else None)
    ct = r.get("controller")
    v = round(ct["12"]["step_ms"], 4) if ct else None
    f["controller_step"] = _fig("one controller step, forward + learning (12 hidden units, CPU time)", "(transputer)",
                                "< 0.2 ms", v, "ms", v is not None and v < 0.2, _why(doc, "controller"),
                                wall_ms=round(ct["12"]["wall_step_ms"], 4) if ct else None)
    mem = r.get("memory")
    v = round(mem["identify_ms"], 4) if mem else None
    why = doc.get("not_built", {}).get("memory") or _why(doc, "memory")
    f["memory_recognition"] = _fig("one memory recognition (SensorimotorMap.identify, CPU time)", "-", "< 1 ms",
                                   v, "ms", v is not None and v < 1.0, why,
                                   learn_ms=round(mem["learn_ms"], 3) if mem else None,
                                   tracked_in_git=_tracked("services/memory/som.py") if mem else None)
    rss: dict[str, float] | None = None
    for src in ("lockstep", "realtime"):
        if r.get(src):
            runs = r[src]["runs"] if src == "lockstep" else [r[src]]
            rss = {}
            for run_ in runs:
                for n, mb in run_["peak_rss_mb"].items():
                    rss[n] = max(rss.get(n, 0.0), mb)
            break
    plant_mb = rss.get("plant") if rss else None
    others = {n: mb for n, mb in (rss or {}).items() if n != "plant"}
    worst = max(others.values()) if others else None
    f["rss_plant"] = _fig("peak RSS, plant process", "-", "< 400 MB", plant_mb, "MB",
                          plant_mb is not None and plant_mb < 400, _why(doc, "lockstep"))
    f["rss_others"] = _fig("peak RSS, largest other process", "-", "< 150 MB", worst, "MB",
                           worst is not None and worst < 150, _why(doc, "lockstep"), per_process=rss)

    sz = r.get("image_size")
    f["scaling_image_size"] = _fig("image formation + vision vs image size (240/480/960 px), 960/480 ratio", "-",
                                   "reported", round(sz["960"]["total_ms"] / sz["480"]["total_ms"], 2) if sz else None,
                                   "x", None, _why(doc, "image_size"),
                                   total_ms={k: round(v["total_ms"], 2) for k, v in sz.items()} if sz else None,
                                   render_ms={k: round(v["render_ms"], 2) for k, v in sz.items()} if sz else None,
                                   vision_ms={k: round(v["vision_ms"], 2) for k, v in sz.items()} if sz else None)
    f["scaling_hidden_units"] = _fig("controller step vs hidden units (6/12/24/48), 48/6 ratio", "-", "reported",
                                     round(ct["48"]["step_ms"] / ct["6"]["step_ms"], 2) if ct else None, "x", None,
                                     _why(doc, "controller"),
                                     step_ms={k: round(v["step_ms"], 4) for k, v in ct.items()} if ct else None)
    hd = r.get("heads")
    per_head = {k: v["per_head_sim_per_wall"] for k, v in hd.items()} if hd else {}
    if ls and "1" not in per_head:
        per_head = {"1": round(ls["median"], 3), **per_head}
    missing = [n for n in ("1", "2", "3") if n not in per_head]
    f["scaling_heads"] = _fig("lockstep sim s per wall s per head, 1/2/3 heads on one router (3 heads)", "-",
                              "reported", per_head.get("3"), "x", None,
                              ("3 heads not run in --quick" if quick else _why(doc, "heads")),
                              per_head=per_head,
                              aggregate={k: v["aggregate_sim_per_wall"] for k, v in hd.items()} if hd else None,
                              missing=missing or None,
                              note="1 head taken from the lockstep benchmark" if hd and "1" not in hd else None)
    rh = r.get("realtime_heads")
    crit = rh["criterion"] if rh else {"late_pct_max": loop.REALTIME_LATE_PCT_MAX, "min_hz": loop.REALTIME_MIN_HZ,
                                       "answered_pct_min": loop.REALTIME_ANSWERED_PCT_MIN}
    f["realtime_heads"] = _fig(
        f"realtime: full heads on one router, each holding 30 Hz (<= {crit['late_pct_max']:g} % late, "
        f">= {crit['min_hz']:g} Hz, >= {crit['answered_pct_min']:g} % of frames answered)"
        + (f" ({rh['duration_s']:.0f} s runs{', --quick' if quick else ''})" if rh else ""),
        "1", "reported", rh["held"] if rh else None, "heads", None, _why(doc, "realtime_heads"),
        capped=rh["capped"] if rh else None, max_heads=rh["max_heads"] if rh else None,
        load_average_start=rh["load_average_start"] if rh else None,
        per_count={n: {h: {k: s[k] for k in ("frame_rate_hz", "late_share_pct", "answered_pct", "held")}
                       for h, s in run["heads"].items()} for n, run in rh["runs"].items()} if rh else None)
    ch = r.get("crossing_hosts")
    f["crossing_hosts"] = _fig(
        "cost of crossing hosts: lockstep wall ms per frame added when the controllers and memory run on "
        "a second host (network namespace, veth link)", "-", "reported",
        round(ch["added_ms_per_frame"], 2) if ch else None, "ms/frame", None,
        doc.get("skipped", {}).get("crossing_hosts") or _why(doc, "crossing_hosts"),
        one_host_ms=round(ch["one_host_ms_per_frame"], 2) if ch else None,
        two_hosts_ms=round(ch["two_hosts_ms_per_frame"], 2) if ch else None)
    return f

