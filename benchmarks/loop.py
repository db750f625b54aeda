"""The whole multi-process loop: lockstep speed, realtime timing and latency, several heads.

Every figure here is taken by an *observer*: this benchmark's own Zenoh client on the
stack's router, subscribed to the plant's ``clock`` and to every controller's
``joint/*/command`` (and, for the latency split, vision's answers), stamping each
sample with the wall clock (``time.time()``, the clock the plant's ``Clock.wall`` uses;
one host, so one clock). The services are run exactly as deployed (``escher run …``);
nothing in them is instrumented.

- **Lockstep speed**: simulated seconds per wall second between the first and the last
  frame after a warm-up, from the plant's own ``Clock.t`` and ``Clock.wall``.
- **Realtime**: frame rate held (frames over the wall span of their ``Clock.wall``),
  late frames as the plant counts them (published more than half a period after due;
  from its end-of-run log line) and the observer's view of the clock's inter-frame gaps.
- **Latency, capture to command**: realtime, ``--delay 0``. For frame k,
  ``arrival(last of the four commands answering k) − Clock.wall(k)``, where
  ``Clock.wall(k)`` is stamped by the plant just before it renders frame k. The observer
  hears a command when the plant does (both are subscribers of the same router), so this
  is the time from the start of capture to the command reaching the plant; the plant then
  applies it on its next wake-up (with ``--delay 0``: at once, it is idle between frames).
  The emulated delay is excluded by construction. The split: capture → both eyes'
  observations heard, and observations → last command.
- **Several heads in realtime**: 1, 2, 3 … full heads (plant ``--clock realtime``,
  vision ``--latest-only``, four controllers) on one router, until one misses its rate.
  Per head, over the wall window in which every head runs: frame rate, late frames (the
  plant's rule, more than half a period behind the schedule, from ``Clock.wall``) and the
  share of frames answered by all four controllers. The machine's load average and what
  other processes took of its CPU meanwhile (``/proc/stat``) are kept with the result.
"""

from __future__ import annotations

import datetime as _dt
import json
import os
import statistics
import threading
import time
from collections import defaultdict
from typing import Any

import numpy as np

from escher.schemas import codec
from escher.schemas.messages import Clock, JointCommand, TargetObservation

from .procs import JOINTS, Stack, cpu_seconds, plant_summary, start_head, start_plant, start_services


class Observer:
    """Wall-clock arrival of clock ticks, observations and commands of one or more heads."""

    def __init__(self, stack: Stack, heads: list[str], observations: bool = False) -> None:
        self._lock = threading.Lock()
        self.samples: list[tuple[float, str, bytes]] = []
        self._handles = []
        assert stack.bus is not None
        for head in heads:
            exprs = [f"escher/{head}/clock", f"escher/{head}/joint/*/command"]
            if observations:
                exprs += [f"escher/{head}/vision/*/target", f"escher/{head}/plant/camera/*"]
            for expr in exprs:
                self._handles.append(stack.bus.subscribe(expr, self._on))

    def _on(self, key: str, payload: bytes) -> None:
        now = time.time()
        if "/plant/camera/" in key:  # only the header matters: keep the frame's bytes out
            head, _ = codec._split(bytes(payload))
            payload = head
        with self._lock:
            self.samples.append((now, key, bytes(payload)))

    def close(self) -> None:
        for h in self._handles:
            h.undeclare()

    def decoded(self, head: str) -> dict[str, list]:
        """Per kind, (arrival, message) for one head."""
        out: dict[str, list] = defaultdict(list)
        prefix = f"escher/{head}/"
        with self._lock:
            samples = list(self.samples)
        for when, key, payload in samples:
            if not key.startswith(prefix):
                continue
            rel = key[len(prefix):]
            if rel == "clock":
                out["clock"].append((when, codec.decode(payload, Clock)))
            elif rel.startswith("joint/"):
                out["command"].append((when, codec.decode(payload, JointCommand)))
            elif rel.startswith("vision/"):
                out["target"].append((when, codec.decode(payload, TargetObservation)))
            elif rel.startswith("plant/camera/"):
                out["camera"].append((when, json.loads(payload)))
        return out


def _sim_rate(clocks: list[Clock], warmup: int) -> tuple[float, int]:
    use = [c for c in clocks if c.frame >= warmup]
    if len(use) < 2:
        raise RuntimeError(f"only {len(use)} frames after the warm-up of {warmup}")
    first, last = use[0], use[-1]
    return (last.t - first.t) / (last.wall - first.wall), len(use)


def _cpu_per_frame(stack: Stack, clocks: list[Clock], warmup: int) -> dict[str, float]:
    """CPU ms per frame of each process over the timed frames (from /proc samples)."""
    use = [c for c in clocks if c.frame >= warmup]
    # Leave the last samples out: the plant's process may be gone before its last frame's.
    start, end = use[0].wall, use[-1].wall - 0.15
    cut = [c for c in use if c.wall <= end]
    cpu = stack.cpu_between(start, end)
    frames = cut[-1].frame - cut[0].frame if len(cut) > 1 else 0
    if not frames:
        return {}
    out = {n: round(1e3 * s / frames, 2) for n, s in cpu.items()}
    out["total"] = round(sum(out.values()), 2)
    return out


def lockstep(duration: float, repeats: int, warmup: int = 15,
             variants: dict[str, dict[str, str]] | None = None) -> dict:
    """Sim s per wall s of router + plant + vision + 4 controllers, ``repeats`` runs.

    ``variants`` (name -> extra environment for every process) are run interleaved with
    the default, repeat by repeat, so their ratios to it come from the same conditions.
    """
    variants = {"default": {}, **(variants or {})}
    rates: dict[str, list[float]] = {v: [] for v in variants}
    runs: dict[str, list[dict]] = {v: [] for v in variants}
    for r in range(repeats):
        for name, env in variants.items():
            head = f"bl{r}{name[:3]}"
            with Stack("lockstep", extra_env=env) as stack:
                stack.start_router(head)
                obs = Observer(stack, [head])
                plant = start_head(stack, head, ["--duration", str(duration)])
                stack.wait_exit(plant, timeout=duration * 5 + 60)
                time.sleep(0.2)  # the last commands in flight
                peaks = stack.peaks()
                obs.close()
                clocks = [m for _, m in obs.decoded(head)["clock"]]
                rate, frames = _sim_rate(clocks, warmup)
                rates[name].append(rate)
                runs[name].append({"sim_per_wall": round(rate, 3), "frames_timed": frames,
                                   "wall_ms_per_frame": round(1e3 / 30 / rate, 2),
                                   "cpu_ms_per_frame": _cpu_per_frame(stack, clocks, warmup),
                                   "plant": plant_summary(plant), "peak_rss_mb": peaks})
    out: dict[str, Any] = {"median": statistics.median(rates["default"]), "runs": runs["default"],
                           "duration_sim_s": duration, "warmup_frames": warmup}
    if len(variants) > 1:
        out["variants"] = {
            name: {"env": variants[name], "median": statistics.median(rates[name]),
                   "ratio_to_default": statistics.median(rates[name]) / out["median"], "runs": runs[name]}
            for name in variants if name != "default"}
    return out


def realtime(duration: float, delay: float = 0.0, env: dict[str, str] | None = None) -> dict:
    """One realtime run: frame rate held, late share, capture-to-command latency."""
    head = "brt"
    with Stack("realtime", extra_env=env or {}) as stack:
        stack.start_router(head)
        obs = Observer(stack, [head], observations=True)
        plant = start_head(stack, head, ["--clock", "realtime", "--delay", str(delay), "--duration", str(duration)],
                           vision_args=["--latest-only"])
        stack.wait_exit(plant, timeout=duration * 2 + 60)
        time.sleep(0.3)
        peaks = stack.peaks()
        obs.close()
        data = obs.decoded(head)
        summary = plant_summary(plant)  # before the stack's directory (and the log) goes
    clocks = {c.frame: (when, c) for when, c in data["clock"]}
    frames = sorted(clocks)
    walls = np.array([clocks[k][1].wall for k in frames])
    gaps = np.diff(walls) * 1e3
    period = clocks[frames[0]][1].period
    rate = (len(frames) - 1) / (walls[-1] - walls[0]) if len(frames) > 1 else float("nan")
    cmd_at: dict[int, dict[str, float]] = defaultdict(dict)
    for when, cmd in data["command"]:
        cmd_at[cmd.frame].setdefault(cmd.joint, when)
    seen: dict[int, dict[str, float]] = defaultdict(dict)
    for when, o in data["target"]:
        seen[o.frame].setdefault(o.eye, when)
    cams: dict[int, dict[str, float]] = defaultdict(dict)
    for when, h in data["camera"]:
        cams[h["frame"]].setdefault(h["eye"], when)
    to_frames = [max(cams[k].values()) - clocks[k][1].wall for k in frames if len(cams.get(k, {})) == 2]
    frames_to_obs = [max(seen[k].values()) - max(cams[k].values()) for k in frames
                     if len(cams.get(k, {})) == 2 and len(seen.get(k, {})) == 2]
    total, to_vision, vision_to_cmd = [], [], []
    for k in frames:
        if len(cmd_at.get(k, {})) < len(JOINTS):
            continue
        wall = clocks[k][1].wall
        done = max(cmd_at[k].values())
        total.append(done - wall)
        if len(seen.get(k, {})) == 2:
            v = max(seen[k].values())
            to_vision.append(v - wall)
            vision_to_cmd.append(done - v)
    lat = np.array(total) * 1e3
    # Late frames as the observer sees them: the schedule is wall_k = start + k·period,
    # start estimated by the least-late frame; late = more than half a period after due
    # (the plant's own rule, on the same stamp it takes before capturing).
    ks = np.array(frames, dtype=float)
    behind = walls - ks * period
    observed_late = int(np.sum(behind - behind.min() > period / 2))
    late = summary["late"] if summary else None
    n = summary["frames"] if summary else len(frames)

    def pct(a: list[float], q: float) -> float | None:
        return float(np.percentile(np.array(a) * 1e3, q)) if a else None

    return {
        "duration_s": duration, "delay_s": delay, "frames_published": n, "frames_heard": len(frames),
        "frame_rate_hz": float(rate), "nominal_hz": 1.0 / period,
        "late_frames": late, "late_share_pct": (100.0 * late / n) if late is not None and n else None,
        "late_frames_observed": observed_late, "late_share_observed_pct": 100.0 * observed_late / len(frames),
        "gap_ms_p50": float(np.percentile(gaps, 50)), "gap_ms_p99": float(np.percentile(gaps, 99)),
        "gap_ms_max": float(gaps.max()),
        "latency_frames": int(lat.size),
        "latency_ms_p50": float(np.percentile(lat, 50)) if lat.size else None,
        "latency_ms_p99": float(np.percentile(lat, 99)) if lat.size else None,
        "latency_ms_max": float(lat.max()) if lat.size else None,
        "capture_to_frames_ms_p50": pct(to_frames, 50), "capture_to_frames_ms_p99": pct(to_frames, 99),
        "frames_to_observations_ms_p50": pct(frames_to_obs, 50),
        "frames_to_observations_ms_p99": pct(frames_to_obs, 99),
        "capture_to_observations_ms_p50": pct(to_vision, 50), "capture_to_observations_ms_p99": pct(to_vision, 99),
        "observations_to_command_ms_p50": pct(vision_to_cmd, 50),
        "observations_to_command_ms_p99": pct(vision_to_cmd, 99),
        "frames_without_all_commands": len(frames) - int(lat.size),
        "plant": summary, "peak_rss_mb": peaks,
    }


def heads(counts: list[int], duration: float, warmup: int = 15) -> dict:
    """Lockstep throughput per head with 1, 2, 3 … full heads on one router.

    Each head's rate is taken over the wall interval in which every head was running
    (the later first frame to the earlier last frame), so the heads truly share the CPU.
    """
    out = {}
    for n in counts:
        names = [f"bh{n}x{i}" for i in range(n)]
        with Stack(f"heads{n}") as stack:
            stack.start_router(names[0])
            obs = Observer(stack, names)
            tokens = [t for h in names for t in start_services(stack, h, prefix=f"{h}-")]
            stack.wait_tokens(tokens)
            plants = [start_plant(stack, h, ["--duration", str(duration)], prefix=f"{h}-") for h in names]
            for p in plants:
                stack.wait_exit(p, timeout=duration * 5 * n + 60)
            obs.close()
            clocks = {h: [m for _, m in obs.decoded(h)["clock"] if m.frame >= warmup] for h in names}
        start = max(c[0].wall for c in clocks.values())
        end = min(c[-1].wall for c in clocks.values())
        rates = []
        for h in names:
            inside = [c for c in clocks[h] if start <= c.wall <= end]
            if len(inside) < 2:
                raise RuntimeError(f"{n} heads: head {h} has {len(inside)} frames in the common window")
            rates.append((inside[-1].t - inside[0].t) / (inside[-1].wall - inside[0].wall))
        out[str(n)] = {"per_head_sim_per_wall": round(statistics.median(rates), 3),
                       "aggregate_sim_per_wall": round(sum(rates), 3), "common_window_s": round(end - start, 2),
                       "per_head": [round(r, 3) for r in rates]}
    return out


def floor(frames: int, repeats: int, warmup: int = 15) -> dict:
    """Sim s per wall s and ms per frame of the stand-in loop (:mod:`.floor`), 7 processes."""
    import sys

    def argv(*a: str) -> list[str]:
        return [sys.executable, "-m", "escher.benchmarks.floor", *a]

    rates, runs = [], []
    for r in range(repeats):
        head = f"bf{r}"
        with Stack("floor") as stack:
            stack.start_router(head)
            obs = Observer(stack, [head])
            stack.start("floor-vision", "floor", argv("vision", "--head", head), head)
            for j in JOINTS:
                stack.start(f"floor-fel-{j}", "floor", argv("fel", "--joint", j, "--head", head), head)
            stack.wait_tokens([f"escher/{head}/alive/floor-vision"]
                              + [f"escher/{head}/alive/floor-fel-{j}" for j in JOINTS])
            plant = stack.start("floor-plant", "plant", argv("plant", "--head", head, "--frames", str(frames)), head)
            stack.wait_exit(plant, timeout=frames + 60)
            obs.close()
            clocks = [m for _, m in obs.decoded(head)["clock"]]
            cpu = _cpu_per_frame(stack, clocks, warmup)
        rate, n = _sim_rate(clocks, warmup)
        rates.append(rate)
        runs.append({"sim_per_wall": round(rate, 3), "frames_timed": n, "ms_per_frame": round(1e3 / 30 / rate, 3),
                     "cpu_ms_per_frame": cpu})
    med = statistics.median(rates)
    return {"median": med, "ms_per_frame": 1e3 / 30 / med, "runs": runs, "processes": 7}


# ---------------------------------------------------------------------- realtime heads

#: A head holds realtime when, in the window in which every head runs, at most this share
#: of its frames is late (more than half a period behind its schedule) ...
REALTIME_LATE_PCT_MAX = 5.0
#: ... its frames come at this rate or more ...
REALTIME_MIN_HZ = 29.0
#: ... and this share of its frames is answered by all four controllers (vision keeps up).
REALTIME_ANSWERED_PCT_MIN = 95.0


def _machine_cpu_seconds() -> tuple[float, float]:
    """CPU seconds the machine has spent busy since boot (all cores), and stolen by the
    hypervisor (wanted but not given: other guests), from /proc/stat."""
    with open("/proc/stat") as f:
        fields = [int(x) for x in f.readline().split()[1:]] + [0] * 8
    user, nice, system, _idle, _iowait, irq, softirq, steal = fields[:8]
    tick = os.sysconf("SC_CLK_TCK")
    return (user + nice + system + irq + softirq) / tick, steal / tick


def _own_cpu_seconds(stack: Stack) -> float:
    """CPU seconds of the stack's processes and of this (the observer's) process.

    Each process counts with its latest value: read now if it is alive, else the last
    /proc sample the stack took (every 0.1 s) before it exited."""
    latest: dict[str, float] = {}
    for _, cpu in stack.cpu_log:
        latest.update(cpu)
    for p in stack.procs:
        if (c := cpu_seconds(p.popen.pid)) is not None:
            latest[p.name] = c
    own = os.times()
    return sum(latest.values()) + own.user + own.system


def _realtime_head_stats(data: dict[str, list], start: float, end: float, plant: dict | None) -> dict:
    """One head's figures over the common window [start, end] of wall time."""
    clocks = sorted((c for _, c in data["clock"]), key=lambda c: c.frame)
    period = clocks[0].period
    ks = np.array([c.frame for c in clocks], dtype=float)
    walls = np.array([c.wall for c in clocks])
    behind = walls - ks * period  # the schedule's start, as each frame sees it
    late_all = behind - behind.min() > period / 2  # the plant's rule, start = the least-late frame
    inside = (walls >= start) & (walls <= end)
    n = int(inside.sum())
    if n < 2:
        raise RuntimeError(f"{n} frames in the common window of {end - start:.2f} s")
    w = walls[inside]
    gaps = np.diff(w) * 1e3
    answered: dict[int, set[str]] = defaultdict(set)
    for _, cmd in data["command"]:
        answered[cmd.frame].add(cmd.joint)
    frames_in = [int(k) for k in ks[inside]]
    full = sum(1 for k in frames_in if len(answered.get(k, ())) == len(JOINTS))
    late = int(late_all[inside].sum())
    out: dict[str, Any] = {
        "frames_in_window": n,
        "frame_rate_hz": round(float((n - 1) / (w[-1] - w[0])), 3),
        "late_frames": late, "late_share_pct": round(100.0 * late / n, 2),
        "answered_pct": round(100.0 * full / n, 2),
        "gap_ms_p50": round(float(np.percentile(gaps, 50)), 2),
        "gap_ms_p99": round(float(np.percentile(gaps, 99)), 2),
        "gap_ms_max": round(float(gaps.max()), 2),
        "plant": plant,  # the plant's own end-of-run counts (the whole run, start-up included)
        "plant_late_share_pct": (round(100.0 * plant["late"] / plant["frames"], 2)
                                 if plant and plant["frames"] else None),
    }
    failed = []
    if out["late_share_pct"] > REALTIME_LATE_PCT_MAX:
        failed.append(f"{out['late_share_pct']} % late > {REALTIME_LATE_PCT_MAX:g} %")
    if out["frame_rate_hz"] < REALTIME_MIN_HZ:
        failed.append(f"{out['frame_rate_hz']} Hz < {REALTIME_MIN_HZ:g} Hz")
    if out["answered_pct"] < REALTIME_ANSWERED_PCT_MIN:
        failed.append(f"{out['answered_pct']} % of frames answered < {REALTIME_ANSWERED_PCT_MIN:g} %")
    out["held"], out["missed"] = not failed, failed
    return out


def _realtime_heads_once(n: int, duration: float) -> dict:
    names = [f"brh{n}x{i}" for i in range(n)]
    load = list(os.getloadavg())
    with Stack(f"rtheads{n}") as stack:
        stack.start_router(names[0])
        obs = Observer(stack, names)
        tokens = [t for h in names for t in start_services(stack, h, vision_args=["--latest-only"], prefix=f"{h}-")]
        stack.wait_tokens(tokens, timeout=60 + 20 * n)
        (busy0, steal0), own0, t0 = _machine_cpu_seconds(), _own_cpu_seconds(stack), time.monotonic()
        plants = [start_plant(stack, h, ["--clock", "realtime", "--duration", str(duration)], prefix=f"{h}-")
                  for h in names]
        for p in plants:
            stack.wait_exit(p, timeout=duration * 3 + 60)
        (busy1, steal1), own1, t1 = _machine_cpu_seconds(), _own_cpu_seconds(stack), time.monotonic()
        time.sleep(0.3)  # the last commands in flight
        obs.close()
        data = {h: obs.decoded(h) for h in names}
        summaries = {h: plant_summary(p) for h, p in zip(names, plants, strict=True)}
    # A plant's last 0.1 s of CPU before it exits is not sampled: "own" is a slight lower
    # bound, so "others" (what the rest of the machine took meanwhile) an upper bound.
    span = t1 - t0
    for h in names:
        if len(data[h]["clock"]) < 2:
            raise RuntimeError(f"{n} heads: head {h} published {len(data[h]['clock'])} frames")
    start = max(min(c.wall for _, c in data[h]["clock"]) for h in names)
    end = min(max(c.wall for _, c in data[h]["clock"]) for h in names)
    heads_ = {h: _realtime_head_stats(data[h], start, end, summaries[h]) for h in names}
    return {
        "heads": heads_, "held": all(s["held"] for s in heads_.values()),
        "common_window_s": round(end - start, 2), "load_average_start": load,
        "machine_busy_cores": round((busy1 - busy0) / span, 2),
        "own_cores": round((own1 - own0) / span, 2),  # this stack's processes and the observer
        "others_busy_cores_at_most": round(max(0.0, (busy1 - busy0) - (own1 - own0)) / span, 2),
        "stolen_cores": round((steal1 - steal0) / span, 2),
    }


def realtime_heads(max_heads: int, duration: float) -> dict:
    """Realtime (30 Hz) with 1, 2, 3 … full heads on one router, until a head misses its rate.

    Each head is a full stack (plant ``--clock realtime``, vision ``--latest-only``, four
    controllers), all on one router; the figures of each head are taken over the wall
    window in which every head runs. ``held`` is the largest count at which every head
    held realtime (see ``REALTIME_*``); the first count that misses is measured and kept.
    """
    import sys

    load, date = list(os.getloadavg()), _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")
    runs: dict[str, dict] = {}
    held = 0
    for n in range(1, max_heads + 1):
        run = _realtime_heads_once(n, duration)
        runs[str(n)] = run
        for h, s in run["heads"].items():
            print(f"realtime heads {n}: {h} {s['frame_rate_hz']} Hz, {s['late_share_pct']} % late, "
                  f"{s['answered_pct']} % answered{'' if s['held'] else ' MISSED: ' + '; '.join(s['missed'])}",
                  file=sys.stderr, flush=True)
        if not run["held"]:
            break
        held = n
    return {
        "held": held, "capped": held == max_heads, "max_heads": max_heads, "duration_s": duration,
        "criterion": {"late_pct_max": REALTIME_LATE_PCT_MAX, "min_hz": REALTIME_MIN_HZ,
                      "answered_pct_min": REALTIME_ANSWERED_PCT_MIN},
        "load_average_start": load, "load_average_end": list(os.getloadavg()),
        "date": date, "runs": runs,
    }
