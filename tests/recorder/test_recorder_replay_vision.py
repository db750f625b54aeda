"""Re-running vision over a recorded run: `escher play` into a stack without the plant."""

from __future__ import annotations

import subprocess
import threading
from pathlib import Path

from escher_support import escher_command, wait_for_token

from escher.schemas import codec
from escher.schemas.messages import TargetObservation

SAMPLE = Path(__file__).resolve().parents[2] / "recordings" / "sample" / "sample.mcap"


def test_play_the_sample_into_vision(router):
    env = router.env()
    vision = subprocess.Popen(escher_command("run", "vision"), env=env, stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL, start_new_session=True)
    bus = router.client()
    seen: list[TargetObservation] = []
    all_in = threading.Event()

    def on_observation(key: str, payload: bytes) -> None:
        seen.append(codec.decode(payload, TargetObservation))
        if len(seen) >= 30:
            all_in.set()

    handle = bus.subscribe(f"escher/{router.head}/vision/*/target", on_observation)
    try:
        assert wait_for_token(bus, f"escher/{router.head}/alive/vision")
        played = subprocess.run(
            escher_command("play", str(SAMPLE), "--keys", "escher/*/plant/camera/**",
                           "--remap-head", router.head, "--rate", "5"),
            env=env, capture_output=True, text=True, timeout=120)
        assert played.returncode == 0, played.stderr
        assert "played 30 messages" in played.stdout  # 15 frames per eye in the sample
        assert all_in.wait(30), f"vision answered {len(seen)} of 30 frames"
        assert len(seen) == 30
        frames = sorted({o.frame for o in seen})
        assert frames == list(range(0, 90, 6))
        assert sum(o.seen for o in seen) >= 28  # the light is in view in (almost) every frame
    finally:
        handle.undeclare()
        bus.close()
        vision.terminate()
        vision.wait(10)
