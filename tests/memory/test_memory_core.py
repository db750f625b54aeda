"""The memory core: categories, prototypes that a controller plays, and restarts."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from memory_synth import stream

from escher.schemas import codec
from escher.schemas.messages import Category, Prototype
from escher.services.fel.core import FelController, FelParams, JointInput
from escher.services.memory.core import MemoryCore, MemoryParams


def trained(n: int = 40, seed: int = 0, mode: str = "full") -> tuple[MemoryCore, list]:
    core = MemoryCore(MemoryParams(), mode=mode)
    frames, truth = stream(n, seed=seed)
    answers = [a for a in (core.add(f) for f in frames) if a is not None]
    assert len(answers) == n
    return core, answers


def test_categories_and_prototypes_validate_and_are_stamped_after_the_gesture():
    core, answers = trained()
    for a in answers:
        Category.model_validate_json(codec.encode(a.category))
        assert a.category.reproduce == bool(a.prototypes)
    reproduced = [a for a in answers if a.prototypes]
    assert len(reproduced) > len(answers) / 2  # once the classes have emerged
    for a in reproduced:
        assert {p.joint for p in a.prototypes} == set(core.params.joints)
        for p in a.prototypes:
            assert codec.decode(codec.encode(p), Prototype) == p
            assert p.frame == a.category.frame + 1 + core.params.lead
            assert p.kind == "velocity" and p.gate_learning and p.class_id == a.category.class_id


def test_learn_mode_never_reproduces_recall_mode_never_learns():
    core, answers = trained(mode="learn")
    assert not any(a.prototypes for a in answers) and core.map.updates == 40
    weights = core.map.weights.copy()
    core.set_mode("recall")
    frames, _ = stream(10, seed=1)
    later = [a for a in (core.add(f) for f in frames) if a is not None]
    np.testing.assert_array_equal(core.map.weights, weights)
    assert any(a.prototypes for a in later)


def test_generic_motion_has_the_members_mean_amplitude_and_duration():
    core, answers = trained()
    cls = answers[-1].category.class_id
    motion, frames = core.generic_motion(cls)
    members = [core.motor[i] for i in core.map.members(cls)]
    assert frames == round(np.mean([m.frames for m in members]))
    assert motion.shape == (4, frames + 1)
    assert np.abs(motion).max() == pytest.approx(np.mean([m.scale for m in members]), rel=0.25)


def test_a_prototype_drives_a_controller_in_playback_then_it_resumes():
    core, answers = trained()
    a = next(a for a in answers[::-1] if a.prototypes)
    proto = next(p for p in a.prototypes if p.joint == "vergence_left")
    ctl = FelController(FelParams(joint="vergence_left"), mode="adaptive")
    ctl.play(proto)
    updates_before = ctl.net.updates
    steps = []
    for k in range(proto.frame - 2, proto.frame + len(proto.values) + 2):
        steps.append(ctl.step(JointInput(frame=k, t=k / 30, seen=True, error=(40.0, 0.0), q=0.0)))
    played = [s for s in steps if s.kind == "velocity"]
    assert [s.value for s in played] == proto.values
    assert not any(s.learned for s in played)  # learning gated while the prototype plays
    assert steps[0].kind == "position" and steps[-1].kind == "position" and ctl.mode == "adaptive"
    integrated = np.cumsum(proto.values) / 30
    motion, _ = core.generic_motion(proto.class_id)
    np.testing.assert_allclose(integrated, motion[2, 1:] - motion[2, 0], atol=1e-9)
    assert ctl.net.updates >= updates_before


def test_gestures_the_memory_drove_are_not_learned():
    core, _ = trained(20)
    frames, _ = stream(3, seed=2)
    updates = core.map.updates
    for f in frames:
        core.add(dataclasses.replace(f, playback=f.seen))
    assert core.map.updates == updates and core.skipped == 3


def test_restart_restores_the_map_and_the_labelled_patterns(tmp_path):
    core, _ = trained(40)
    path = tmp_path / "memory.npz"
    core.save(path)
    again = MemoryCore(MemoryParams(), mode="full")
    again.restore(path)
    np.testing.assert_array_equal(again.map.weights, core.map.weights)
    np.testing.assert_array_equal(again.map.patterns, core.map.patterns)
    np.testing.assert_array_equal(again.map.unit_class, core.map.unit_class)
    assert again.config() == core.config()
    frames, _ = stream(8, seed=3)
    first = [a.category for a in (core.add(f) for f in frames) if a is not None]
    second = [a.category for a in (again.add(f) for f in frames) if a is not None]
    assert first == second
    assert not list(tmp_path.glob("*.tmp"))


def test_a_state_for_another_layout_is_refused(tmp_path):
    core, _ = trained(12)
    core.save(tmp_path / "m.npz")
    other = MemoryCore(MemoryParams(flow=False))
    with pytest.raises(ValueError, match="values"):
        other.restore(tmp_path / "m.npz")


def test_a_recognised_gesture_triggers_playback_that_gates_learning_an_unrecognised_one_does_not():
    """Precedence of the memory over adaptation (paper §4): a gesture of a known kind is
    recognised and answered by its class's prototype, and the controller playing it does
    not learn; a gesture of a kind never trained is novel: no prototype, and the same
    controller goes on learning from the same input."""
    from memory_synth import MORE_KINDS

    core, _ = trained(60)
    core.set_mode("recall")
    known, _ = stream(4, seed=23)
    unknown, _ = stream(4, seed=22, kinds=MORE_KINDS)
    recognised = [a for a in (core.add(f) for f in known) if a is not None]
    novel = [a for a in (core.add(f) for f in unknown) if a is not None]
    assert len(recognised) == len(novel) == 4
    assert all(a.category.reproduce and not a.category.novel and a.prototypes for a in recognised)
    assert all(a.category.novel and not a.category.reproduce and not a.prototypes for a in novel)
    recognised, novel = recognised[0], novel[0]

    def learning(prototypes: list[Prototype], start: int) -> list[bool]:
        ctl = FelController(FelParams(joint="vergence_left"), mode="adaptive")
        for p in prototypes:
            if p.joint == "vergence_left":
                ctl.play(p)
        return [ctl.step(JointInput(frame=k, t=k / 30, seen=True, error=(40.0, 0.0), q=0.0)).learned
                for k in range(start, start + 20)]

    assert not any(learning(recognised.prototypes, recognised.prototypes[0].frame))
    # (a controller's first update waits for its loop delay: 2 frames)
    assert all(learning(novel.prototypes, recognised.prototypes[0].frame)[2:])
