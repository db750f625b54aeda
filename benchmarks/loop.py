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
"""

from __future__ import annotations

import json
import statistics
import threading
import time
from collections import defaultdict

import numpy as np
from escher.schemas import codec
from escher.schemas.messages import Clock, JointCommand, TargetObservation

from .procs import JOINTS, Stack, plant_summary, start_head, start_plant, start_services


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
    out = {"median": statistics.median(rates["default"]), "runs": runs["default"], "duration_sim_s": duration,
           "warmup_frames": warmup}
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
        "frames_to_observations_ms_p50": pct(frames_to_obs, 50), "frames_to_observations_ms_p99": pct(frames_to_obs, 99),
        "capture_to_observations_ms_p50": pct(to_vision, 50), "capture_to_observations_ms_p99": pct(to_vision, 99),
        "observations_to_command_ms_p50": pct(vision_to_cmd, 50), "observations_to_command_ms_p99": pct(vision_to_cmd, 99),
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
