"""A lockstep memory run is a function of its seed: the memory is a lockstep participant
(escher.lockstep), so its prototypes reach the controllers before the frame after the one
that made them, whatever the machine's speed, and two runs of the same seed record the
same categories, prototypes, memory answers, joint commands and diagnostics, bit for bit,
the mode each controller reports included (a controller goes on as it was until a
prototype's frame, however early the prototype reached it). No prototype is late."""

from __future__ import annotations

import hashlib
import json
from collections import defaultdict
from pathlib import Path

import pytest
from escher_support import free_port

from escher.schemas.codec import decode_any
from escher.schemas.messages import JointCommand, Prototype
from escher.services.experiment.memory_plan import MemoryRun
from escher.services.experiment.memory_stack import execute_memory
from escher.services.experiment.plan import ADAPTIVE, HELD, Run, _joints
from escher.services.plant.stimuli import FixedLight, Gestures, Scenario
from escher.services.recorder.read import Report, read_messages

pytestmark = pytest.mark.system

HASHED = ("memory/category", "memory/answer", "memory/prototype/", "joint/")


STIMULI = {
    # prototypes played in the blanks after gestures (and given up when the next appears)
    "gestures": (20.0, Gestures(cycles=(1, 1), duration_s=(1.0, 1.5), amplitude_m=(0.1, 0.2), blank_s=(0.6, 0.8))),
    # a target held still: episodes of 4 s, answered from the third on by a hold that
    # takes over from the last while the target is in view (the tightest timing)
    "still": (26.0, FixedLight()),
}


def _run(tmp: Path, name: str, stimulus: str) -> Path:
    duration, params = STIMULI[stimulus]
    scenario = Scenario(name=f"{stimulus}_det", seed=7, duration_s=duration + 1, stimulus=params)
    run = Run(name="memory_det", experiment="memory", scenario=scenario, duration_s=duration,
              joints=_joints(HELD, ADAPTIVE, ADAPTIVE, ADAPTIVE))
    # A fresh map in full mode: it learns, and from its first classes on it reproduces.
    mr = MemoryRun(run=run, memory="full", threshold=0.5)
    return execute_memory(mr, tmp / name, free_port(), f"det-{name}", tmp / name / "ck", timeout=600)


def _fingerprint(recording: Path) -> tuple[dict[str, str], list[Prototype], dict[int, dict[str, str]]]:
    """Per relative key, a digest of its payloads in frame order; the prototypes; each
    frame's command modes."""
    by_key: dict[str, list[tuple[int, str]]] = defaultdict(list)
    protos, modes = [], defaultdict(dict)
    for rec in read_messages(recording, Report(recording)):
        rel = rec.key.split("/", 2)[2]
        if not rel.startswith(HASHED):
            continue
        m = decode_any(rec.payload)
        by_key[rel].append((m.frame, hashlib.sha256(rec.payload).hexdigest()))
        if isinstance(m, Prototype):
            protos.append(m)
        elif isinstance(m, JointCommand):
            modes[m.frame][m.joint] = m.mode
    digests = {k: hashlib.sha256(json.dumps(sorted(v)).encode()).hexdigest() for k, v in by_key.items()}
    return digests, protos, modes


@pytest.mark.timeout(1200)
@pytest.mark.parametrize("stimulus", sorted(STIMULI))
def test_a_lockstep_memory_run_is_bit_identical_across_runs_and_never_late(tmp_path, stimulus):
    first, protos, modes = _fingerprint(_run(tmp_path, "a", stimulus))
    assert protos, "the run must reproduce something for the test to mean anything"
    assert {"memory/category", "memory/answer"} <= first.keys()
    # Never late: every joint's command for a prototype's first frame already plays it
    # (a prototype stamped after the run's last frame never plays).
    played = [p for p in protos if p.frame <= max(modes)]
    assert played and all(modes[p.frame].get(p.joint) == "playback" for p in played)
    second, _, _ = _fingerprint(_run(tmp_path, "b", stimulus))
    assert second == first
