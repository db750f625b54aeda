"""SIGKILL the plant mid-run: the launcher restarts it, and the simulated world starts
over from frame 0 (the plant is the world: its physics and its clock are not
checkpointed). The controllers are not restarted: they gather the new run's frames
(:class:`escher.lockstep.FrameAssembler` starts over when the frames go back) and answer
them with the weights they learned, so the new run tracks from its first seconds, where
the first run, learning from nothing, did not. The recorder starts a new file when the
plant's frames go back, so each run has its own recording.
"""

from __future__ import annotations

import threading

import numpy as np
import pytest
from fault_support import HeadStack, Probe, Series, load_series

from escher.node import query_config
from escher.schemas.codec import decode
from escher.schemas.messages import JOINTS, Clock

LEARN_S = 10.0  # simulated seconds of the first run before the kill
AGAIN_S = 6.0  # simulated seconds of the second run watched


class _Runs:
    """The clock's frames, split into runs where they go back."""

    def __init__(self, stack: HeadStack) -> None:
        self.runs: list[list[int]] = [[]]
        self._cond = threading.Condition()
        self._handle = stack.bus.subscribe(f"escher/{stack.head}/clock", self._on)

    def _on(self, key: str, payload: bytes) -> None:
        frame = decode(payload, Clock).frame
        with self._cond:
            if self.runs[-1] and frame < self.runs[-1][-1]:
                self.runs.append([])
            self.runs[-1].append(frame)
            self._cond.notify_all()

    def wait(self, run: int, frame: int, timeout: float = 120.0) -> None:
        with self._cond:
            if not self._cond.wait_for(lambda: len(self.runs) > run and self.runs[run]
                                       and self.runs[run][-1] >= frame, timeout):
                pytest.fail(f"timed out waiting for frame {frame} of run {run}: "
                            f"{[(r[0], r[-1]) for r in self.runs if r]}")

    def close(self) -> None:
        self._handle.undeclare()


def _error(series) -> np.ndarray:
    """True eccentricity of the light, mean of both eyes, deg, per frame."""
    return (series.ecc["left"] + series.ecc["right"]) / 2


@pytest.mark.timeout(300)
def test_a_killed_plant_is_restarted_and_the_learned_controllers_track_its_new_run(stack: HeadStack):
    stack.up()
    runs = _Runs(stack)
    probe = Probe(stack.bus, stack.head)
    try:
        runs.wait(0, int(LEARN_S * 30))
        before = {j: p["updates"] for j, p in stack.controller_params().items()}
        stack.kill("plant")
        stack.restarted("plant", 1)
        runs.wait(1, int(AGAIN_S * 30))
        after = {j: p["updates"] for j, p in stack.controller_params().items()}
        plant = query_config(stack.bus, stack.head, "plant").params
        ps = stack.ps()
    finally:
        probe.close()
        runs.close()
        stack.down()
    # Only the plant was restarted; the controllers kept their processes and their weights.
    assert {name: row["restarts"] for name, row in ps.items()} == {name: int(name == "plant") for name in ps}
    learning = [j for j in JOINTS if j != "pan"]  # pan is held in this head
    assert all(after[j] > before[j] for j in learning), (before, after)
    # The new run starts at frame 0 and every frame of it is answered in lockstep.
    assert runs.runs[1][0] == 0 and plant["misses"] == 0, (runs.runs[1][:5], plant)
    files = stack.recordings()
    assert len(files) == 2, f"one recording per run, found {files}"
    first, second = (load_series([f]) for f in files)
    window = slice(0, int(AGAIN_S * 30))
    for joint in learning:
        assert second.commanded[joint][window].mean() > 0.95, joint
    # What the controllers learned in the first run, they bring to the second: the same
    # light from the same start, tracked better than when they started from nothing
    # (after the first second, which both spend acquiring the light from the rest pose).
    after = slice(30, int(AGAIN_S * 30))

    def early(s: Series) -> float:
        return float(np.sqrt(np.nanmean(_error(s)[after] ** 2)))

    print(f"plant restart: RMS eccentricity from 1 s to {AGAIN_S:.0f} s, first run "
          f"{early(first):.2f} deg (learning from nothing), second run {early(second):.2f} deg "
          f"(with what it learned)")
    assert early(second) < 0.7 * early(first), (early(first), early(second))
