"""Regenerate the committed sample recording (``recordings/sample/sample.mcap``).

A private router on a free loopback port, the recorder, four oracle joints
(``--input truth``) and the plant (``smooth_light``, a fixed seed, lockstep, a fixed
frame count), each its own process as in a real stack. The recorder uses a fixed
``--epoch``, so the simulated content and every log time are the same on every run;
only the ``Clock.wall`` stamps (and so the compressed bytes) differ.

    python -m escher.services.recorder.sample [-o FILE] [--frames N] [--seed S]
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from escher.bus import ZenohBus
from escher.errors import EscherError
from escher.launch.harness import free_port
from escher.node import query_config
from escher.schemas.messages import JOINTS
from escher.zconf import ZenohSettings

DEFAULT_OUT = Path("recordings/sample/sample.mcap")
EPOCH_S = 1_700_000_000.0
RECORDER = "sample-recorder"


def _wait_token(bus: ZenohBus, keyexpr: str, timeout: float = 30.0) -> None:
    event = threading.Event()

    def on_token(key: str, alive: bool) -> None:
        if alive:
            event.set()

    handle = bus.watch_liveliness(keyexpr, on_token, history=True)
    try:
        if not event.wait(timeout):
            raise EscherError(f"{keyexpr} did not come up within {timeout} s")
    finally:
        handle.undeclare()


def _wait_recorded(bus: ZenohBus, head: str, expected: dict[str, int], timeout: float = 30.0) -> None:
    """Poll the recorder's config until it has written ``expected`` messages per key."""
    deadline = time.monotonic() + timeout
    received: dict[str, int] = {}
    while time.monotonic() < deadline:
        received = query_config(bus, head, RECORDER).received
        if all(received.get(k, 0) >= n for k, n in expected.items()):
            return
        time.sleep(0.1)  # polling a counter that is still rising, not a readiness guess
    raise EscherError(f"the recorder wrote {received}, expected at least {expected}")


def _escher(*args: str) -> list[str]:
    return [sys.executable, "-m", "escher.cli", *args]


def _stop(proc: subprocess.Popen, timeout: float = 10.0) -> int:
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGTERM)
    try:
        return proc.wait(timeout)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        return proc.wait()


def make_sample(out: Path = DEFAULT_OUT, *, frames: int = 90, seed: int = 1, head: str = "head",
                image_every: int = 6) -> Path:
    """Run the stack once and write its recording to ``out`` (replacing it).

    Camera frames are kept every ``image_every`` frames (5 Hz by default) to keep the
    file a few MB; everything else at the full 30 Hz. Raises if a message was lost on
    the way (the recorder counts gaps in frame indices), so a sample is always whole.
    """
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    env = dict(os.environ, ESCHER_CONNECT=endpoint, ESCHER_HEAD=head, ESCHER_LOG_LEVEL="WARNING")
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(dir=out.parent)) / out.name
    spawn: dict = {"env": env, "stdout": subprocess.DEVNULL, "stderr": subprocess.DEVNULL,
                   "start_new_session": True}
    procs: list[subprocess.Popen] = [subprocess.Popen(_escher("router", "--listen", endpoint, "--head", head), **spawn)]
    bus = None
    try:
        bus = ZenohBus.open(ZenohSettings(connect=[endpoint]))
        _wait_token(bus, f"escher/{head}/alive/router")
        recorder = subprocess.Popen(
            [sys.executable, "-m", "escher.cli", "record", "-o", str(tmp),
             "--epoch", str(EPOCH_S), "--name", RECORDER,
             "--image-every", str(image_every), f"escher/{head}/**"], **spawn)
        procs.append(recorder)
        _wait_token(bus, f"escher/{head}/alive/{RECORDER}")
        for joint in JOINTS:
            procs.append(subprocess.Popen(_escher("run", "oracle", "--joint", joint, "--input", "truth"), **spawn))
        for joint in JOINTS:
            _wait_token(bus, f"escher/{head}/lockstep/{joint}/oracle-{joint}")
        plant = subprocess.run(
            _escher("run", "plant", "--stimulus", "smooth_light", "--seed", str(seed), "--clock", "lockstep",
                    "--participants", str(len(JOINTS)), "--frames", str(frames)),
            env=env, capture_output=True, text=True, timeout=300, check=False)
        if plant.returncode != 0:
            raise EscherError(f"the plant failed ({plant.returncode}): {plant.stderr[-500:]}")
        prefix = f"escher/{head}/"
        expected = {prefix + "plant/camera/right": frames,
                    **{prefix + f"joint/{j}/command": frames for j in JOINTS}}
        _wait_recorded(bus, head, expected)
        gaps = query_config(bus, head, RECORDER).params.get("gaps", 0)
        if gaps:
            raise EscherError(f"{gaps} messages were lost on the way to the recorder")
        if _stop(recorder) != 0:
            raise EscherError("the recorder did not stop cleanly")
        os.replace(tmp, out)
    finally:
        if bus is not None:
            bus.close()
        for proc in reversed(procs):
            _stop(proc)
        if tmp.parent.exists():
            for leftover in tmp.parent.iterdir():
                leftover.unlink()
            tmp.parent.rmdir()
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m escher.services.recorder.sample",
                                     description="regenerate the committed sample recording")
    parser.add_argument("-o", "--output", type=Path, default=DEFAULT_OUT)
    parser.add_argument("--frames", type=int, default=90, help="frames at 30 Hz (default 90: 3 s)")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--image-every", type=int, default=6, help="keep every Nth camera frame (default 6)")
    args = parser.parse_args(argv)
    for attempt in range(1, 4):
        try:
            path = make_sample(args.output, frames=args.frames, seed=args.seed, image_every=args.image_every)
            break
        except EscherError as exc:
            print(f"sample: attempt {attempt}: {exc}", file=sys.stderr)
    else:
        return 1
    print(f"wrote {path} ({path.stat().st_size:,} bytes)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
