"""Per-stage costs in one process: image formation, vision, a controller step, a plant frame.

Each figure is the median over many repetitions, on one OpenCV thread unless said
otherwise (the loop's processes share two cores, so a second thread mostly buys
contention). Frames come from the plant's own renderer (:mod:`escher.services.vision.scenes`)
with the head sweeping and a point light moving, so every frame has fresh ray maps,
ego-motion and target motion.
"""

from __future__ import annotations

import cProfile
import io
import math
import pstats
import time
from collections.abc import Callable

import cv2
import numpy as np

from escher.schemas.messages import EYES, JOINTS, Frame, JointCommand
from escher.services.optics.lens import LensModel
from escher.services.vision.core import VisionConfig, VisionCore
from escher.services.vision.scenes import Scene, light, rest_joints


def _poses(frames: int, period: float = 1 / 30):
    for k in range(frames):
        t = k * period
        q = rest_joints(pan=20 * math.sin(2 * math.pi * 0.5 * t), tilt=5 * math.sin(2 * math.pi * 0.3 * t),
                        vergence_left=-2.0, vergence_right=2.0)
        point = np.array([2.0, 0.3 * math.sin(2 * math.pi * 0.2 * t), 0.13 + 0.1 * math.cos(2 * math.pi * 0.2 * t)])
        yield k, t, q, point


def lens_for(size: int) -> LensModel:
    """ESCHeR's lens scaled to a ``size`` × ``size`` image (r(θ1) in proportion to 140 px at 480)."""
    return LensModel(width=size, height=size, r_theta1_px=140.0 * size / 480.0)


class _Pipeline:
    """Both eyes' image formation and vision at one image size."""

    def __init__(self, size: int) -> None:
        self.size = size
        lens = lens_for(size)
        self.scene = Scene(lens=lens)
        cfg = VisionConfig(width=size, height=size)
        self.cores = {eye: VisionCore(eye, cfg, lens) for eye in EYES}
        self.wall: dict[str, list[float]] = {"render": [], "vision": []}
        self.cpu: dict[str, list[float]] = {"render": [], "vision": []}

    def frame(self, k: int, t: float, q: dict[str, float], point: np.ndarray) -> None:
        n = self.size
        w0, c0 = time.perf_counter(), time.thread_time()
        imgs = {eye: self.scene.image(eye, q, [light(point)])[0] for eye in EYES}
        w1, c1 = time.perf_counter(), time.thread_time()
        msgs = {eye: Frame(t=t, frame=k, eye=eye, width=n, height=n, step=n, data=imgs[eye].tobytes())
                for eye in EYES}
        w2, c2 = time.perf_counter(), time.thread_time()
        for eye in EYES:
            self.cores[eye].process(msgs[eye])
        w3, c3 = time.perf_counter(), time.thread_time()
        if k:  # the first frame has no flow to compute
            self.wall["render"].append(w1 - w0)
            self.wall["vision"].append(w3 - w2)
            self.cpu["render"].append(c1 - c0)
            self.cpu["vision"].append(c3 - c2)

    def result(self) -> dict[str, float]:
        out: dict[str, float] = {"frames": len(self.wall["render"]), "size_px": self.size}
        for clock, data in (("", self.cpu), ("wall_", self.wall)):
            r, v = np.array(data["render"]) * 1e3, np.array(data["vision"]) * 1e3
            out.update({f"{clock}render_ms": float(np.median(r)), f"{clock}vision_ms": float(np.median(v)),
                        f"{clock}total_ms": float(np.median(r + v)),
                        f"{clock}total_p95_ms": float(np.percentile(r + v, 95))})
        return out


def image_and_vision(frames: int, sizes: tuple[int, ...] = (480,)) -> dict[int, dict[str, float]]:
    """Median ms per frame of both eyes' image formation, both eyes' vision, and their sum,
    per image size: thread CPU time (``*_ms``, the work's own cost, which other processes
    on the machine do not inflate by preempting it) and wall time (``wall_*_ms``).

    Timed frame by frame: ``render`` is the two ``Renderer.render`` calls, ``vision`` the
    two ``VisionCore.process`` calls on those frames. Several sizes are interleaved frame
    by frame, so a burst of load elsewhere on the machine hits them all alike and their
    ratios hold.
    """
    pipes = [_Pipeline(n) for n in sizes]
    for k, t, q, point in _poses(frames + 1):
        for pipe in pipes:
            pipe.frame(k, t, q, point)
    return {pipe.size: pipe.result() for pipe in pipes}


def controller_step(hidden: tuple[int, ...] = (12,), repeats: int = 40, inner: int = 50) -> dict[int, dict[str, float]]:
    """Median ms of one ``FelController.step`` (adaptive: forward and a learning update) per
    hidden-layer size, the sizes interleaved repeat by repeat (ratios within one run);
    thread CPU time (``step_ms``) and wall time (``wall_step_ms``)."""
    from escher.services.fel.core import FelController, FelParams, JointInput

    rng = np.random.default_rng(0)
    errors = rng.normal(0.0, 40.0, (1024, 2))
    inputs = [JointInput(frame=i, t=i / 30, seen=True, error=(float(e[0]), float(e[1])),
                         flow=(float(e[1]), float(e[0])), q=0.01 * float(e[0]), qdot=0.0)
              for i, e in enumerate(errors)]
    ctls = {h: FelController(FelParams(joint="pan", hidden=h), mode="adaptive") for h in hidden}
    cpu: dict[int, list[float]] = {h: [] for h in hidden}
    wall: dict[int, list[float]] = {h: [] for h in hidden}
    k = 0
    for r in range(repeats + 2):
        for h, ctl in ctls.items():
            w0, c0 = time.perf_counter(), time.thread_time()
            for i in range(k, k + inner):
                ctl.step(inputs[i % 1024])
            if r >= 2:  # warm-up
                cpu[h].append((time.thread_time() - c0) / inner)
                wall[h].append((time.perf_counter() - w0) / inner)
        k += inner
    return {h: {"step_ms": float(np.median(cpu[h])) * 1e3, "wall_step_ms": float(np.median(wall[h])) * 1e3,
                "updates": ctls[h].net.updates, "steps": k} for h in hidden}


def plant_frame(frames: int) -> dict[str, float]:
    """Median thread CPU ms of one lockstep plant frame in process: physics to the frame's
    time, both eyes rendered, truth, messages built and encoded."""
    from escher.schemas import codec
    from escher.services.plant.core import PlantCore
    from escher.services.plant.driver import SimDriver
    from escher.services.plant.stimuli import Scenario, SmoothLight

    driver = SimDriver(Scenario(stimulus=SmoothLight()))
    core = PlantCore(driver)
    parts: dict[str, list[float]] = {"capture": [], "encode": [], "render": []}
    grab = driver.grab
    clock = time.thread_time  # CPU time of this thread: the work's own cost

    def timed_grab():
        t0 = clock()
        out = grab()
        parts["render"].append(clock() - t0)
        return out

    driver.grab = timed_grab  # type: ignore[method-assign]
    try:
        for i in range(frames + 10):
            t0 = clock()
            cap = core.capture(0.0)
            t1 = clock()
            for msg in (cap.clock, cap.joints, core.truth(), *cap.frames.values()):
                if msg is not None:
                    codec.encode(msg)
            t2 = clock()
            k = cap.clock.frame
            for j in JOINTS:
                core.submit(JointCommand(t=cap.clock.t, frame=k, joint=j, kind="position",
                                         value=0.2 * math.sin(0.05 * k + JOINTS.index(j))))
            if i >= 10:
                parts["capture"].append(t1 - t0)
                parts["encode"].append(t2 - t1)
    finally:
        driver.close()
    med = {k: float(np.median(v[10:] if k == "render" else v)) * 1e3 for k, v in parts.items()}
    return {"frame_ms": med["capture"] + med["encode"], "render_ms": med["render"],
            "physics_truth_messages_ms": med["capture"] - med["render"], "encode_ms": med["encode"]}


def profile(frames: int, top: int = 12) -> dict[str, object]:
    """cProfile of the plant's frame and of vision's frame: the top functions by own time."""
    from escher.schemas import codec
    from escher.services.plant.core import PlantCore
    from escher.services.plant.driver import SimDriver
    from escher.services.plant.stimuli import Scenario, SmoothLight

    def table(prof: cProfile.Profile, n: int) -> tuple[list[dict[str, object]], float]:
        st = pstats.Stats(prof, stream=io.StringIO())
        # (typeshed's Stats lacks the total_tt and stats attributes it has)
        total = st.total_tt  # type: ignore[attr-defined]
        rows = []
        for (file, line, fn), (_cc, nc, tt, ct, _) in sorted(st.stats.items(),  # type: ignore[attr-defined]
                                                             key=lambda kv: -kv[1][2])[:n]:
            short = file.split('/site-packages/')[-1].replace('/work/main/', '')
            where = fn if file == "~" else f"{short}:{line}({fn})"
            rows.append({"function": where, "calls_per_frame": round(nc / frames, 2),
                         "own_ms_per_frame": round(1e3 * tt / frames, 3), "share_pct": round(100 * tt / total, 1),
                         "cumulative_ms_per_frame": round(1e3 * ct / frames, 3)})
        return rows, 1e3 * total / frames

    driver = SimDriver(Scenario(stimulus=SmoothLight()))
    core = PlantCore(driver)
    try:
        for _ in range(10):
            core.capture(0.0)
        prof = cProfile.Profile()
        prof.enable()
        for _ in range(frames):
            cap = core.capture(0.0)
            for msg in (cap.clock, cap.joints, core.truth(), *cap.frames.values()):
                codec.encode(msg)  # type: ignore[arg-type]  # a simulated plant always has its truth
            k = cap.clock.frame
            for j in JOINTS:
                core.submit(JointCommand(t=cap.clock.t, frame=k, joint=j, kind="position",
                                         value=0.2 * math.sin(0.05 * k + JOINTS.index(j))))
        prof.disable()
    finally:
        driver.close()
    plant_rows, plant_ms = table(prof, top)

    scene = Scene()
    cores = {eye: VisionCore(eye) for eye in EYES}
    data = []
    for k, t, q, point in _poses(frames + 1):
        data.append({eye: codec.encode(scene.frame(eye, q, [light(point)], t=t, index=k)[0]) for eye in EYES})
    for eye in EYES:
        cores[eye].process(codec.decode(data[0][eye], Frame))
    prof = cProfile.Profile()
    prof.enable()
    for pair in data[1:]:
        for eye in EYES:
            cores[eye].process(codec.decode(pair[eye], Frame))
    prof.disable()
    vision_rows, vision_ms = table(prof, top)
    return {"frames": frames, "note": "cProfile adds overhead per Python call; shares matter, not totals",
            "plant": {"profiled_ms_per_frame": round(plant_ms, 3), "top": plant_rows},
            "vision": {"profiled_ms_per_frame": round(vision_ms, 3), "top": vision_rows}}


def codec(repeats: int = 30, inner: int = 100) -> dict[str, float]:
    """Median µs to encode and to decode (with validation) one 480 × 480 Frame and one JointCommand."""
    from escher.schemas import codec as c

    img = np.random.default_rng(0).integers(0, 256, (480, 480), dtype=np.uint8)
    frame = Frame(t=1.0, frame=3, eye="left", width=480, height=480, step=480,
                  joints={j: 0.1 for j in JOINTS}, data=img.tobytes())
    cmd = JointCommand(t=1.0, frame=3, joint="pan", kind="position", value=0.1)
    fp, cp = c.encode(frame), c.encode(cmd)
    cases = {"frame_encode_us": lambda: c.encode(frame), "frame_decode_us": lambda: c.decode(fp, Frame),
             "command_encode_us": lambda: c.encode(cmd), "command_decode_us": lambda: c.decode(cp, JointCommand)}
    costs: dict[str, list[float]] = {k: [] for k in cases}
    for _ in range(repeats):
        for k, fn in cases.items():
            t0 = time.perf_counter()
            for _ in range(inner):
                fn()
            costs[k].append((time.perf_counter() - t0) / inner)
    return {k: float(np.median(v)) * 1e6 for k, v in costs.items()}


def memory(patterns: int = 60, repeats: int = 30, inner: int = 20) -> dict[str, object]:
    """Median CPU ms of one memory recognition: ``SensorimotorMap.identify`` of one pattern
    (winner, quantisation error, class, k-NN membership; the map unchanged), on a map that
    has learned ``patterns`` patterns drawn from four clusters; and of one learning step.

    Raises ``NotBuilt`` when the memory service is not importable, or its API is not the
    one measured here (the service was being built when this benchmark was written).
    """
    try:
        from escher.services.memory.core import MemoryParams
        from escher.services.memory.som import SensorimotorMap
    except ImportError as exc:
        raise NotBuilt(f"not built yet: {exc}") from exc
    try:
        params = MemoryParams()
        length = params.spec().length
        rng = np.random.default_rng(0)
        centres = rng.normal(0.0, 1.0, (4, length))
        data = centres[rng.integers(0, 4, patterns + 64)] + rng.normal(0.0, 0.1, (patterns + 64, length))
        smap = SensorimotorMap(length, params.som)
        learn: list[float] = []
        for x in data[:patterns]:
            c0 = time.thread_time()
            smap.learn(x)
            learn.append(time.thread_time() - c0)
        probe = data[patterns:]
        cpu = []
        for r in range(repeats):
            c0 = time.thread_time()
            for i in range(inner):
                smap.identify(probe[(r * inner + i) % len(probe)])
            cpu.append((time.thread_time() - c0) / inner)
    except (AttributeError, TypeError) as exc:
        raise NotBuilt(f"the memory's API is not the one this benchmark knows: {exc}") from exc
    return {"identify_ms": float(np.median(cpu)) * 1e3, "learn_ms": float(np.median(learn[len(learn) // 2:])) * 1e3,
            "pattern_length": length, "patterns_learned": patterns, "classes": len(smap.classes)}


class NotBuilt(RuntimeError):
    """A benchmarked component does not exist (yet) in this checkout."""


def with_threads(n: int, fn: Callable[[], dict]) -> dict:
    """Run ``fn`` with OpenCV on ``n`` threads, restoring the previous setting."""
    before = cv2.getNumThreads()
    cv2.setNumThreads(n)
    try:
        return fn()
    finally:
        cv2.setNumThreads(before)
