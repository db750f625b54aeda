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
    for k in range(proto.frame - 2, proto.frame + len(proto.values) + 2):  # (an error it tolerates)
        steps.append(ctl.step(JointInput(frame=k, t=k / 30, seen=True, error=(5.0, 0.0), q=0.0)))
    played = [s for s in steps if s.kind == "velocity"]
    assert [s.u_nn for s in played] == proto.values  # the prototype in the network's place
    assert all(s.value == pytest.approx(s.u_nn + s.u_fb) and s.u_fb != 0.0 for s in played)  # and the reflex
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


def _played(prototypes: list[Prototype], frames: list[tuple[int, bool, float]]) -> list:
    """A vergence_left controller, adaptive, given the memory's prototypes and then stepped
    through ``frames`` (frame, target seen, horizontal image error px): its steps."""
    ctl = FelController(FelParams(joint="vergence_left"), mode="adaptive")
    for p in prototypes:
        if p.joint == "vergence_left":
            ctl.play(p)
    return [ctl.step(JointInput(frame=k, t=k / 30, seen=seen, error=(e, 0.0), q=0.0)) for k, seen, e in frames]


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
    start = recognised.prototypes[0].frame
    # the target in view, moving as played (an image error the playback tolerates)
    frames = [(k, True, 5.0) for k in range(start - 3, start + 20)]
    played = _played(recognised.prototypes, frames)[3:]
    assert [s.kind for s in played] == ["velocity"] * 20 and not any(s.learned for s in played)
    # (a controller's first update waits for its loop delay: 2 frames)
    assert all(s.learned for s in _played(novel.prototypes, frames)[2:])


def test_a_playback_yields_when_the_target_reappears_or_moves_otherwise():
    """A prototype answers the gesture just seen; it must never stand in for the next one.
    Played in the blank after its gesture, it gives way to tracking on the frame the target
    reappears; played while the target is in view, on the frame the joint's image error
    exceeds its ``yield_px`` (the target moves otherwise than the motion played). The
    controller then tracks and learns again."""
    core, _ = trained(60)
    core.set_mode("recall")
    answer = next(a for a in (core.add(f) for f in stream(2, seed=23)[0]) if a is not None and a.prototypes)
    protos = answer.prototypes
    start, values = protos[0].frame, next(p.values for p in protos if p.joint == "vergence_left")
    assert len(values) > 30 and protos[0].yield_px == core.params.yield_px
    end = answer.category.frame
    # the blank after the gesture; 8 frames into the playback, the next gesture appears
    frames = ([(k, False, 0.0) for k in range(end + 1, start + 8)]
              + [(k, True, 40.0) for k in range(start + 8, start + 14)])
    steps = _played(protos, frames)
    playing = [s for s in steps if s.kind == "velocity"]
    assert [s.value for s in playing] == values[:8]
    after = steps[len(frames) - 6:]
    assert [s.kind for s in after] == ["position"] * 6  # tracking from the frame it reappeared
    assert [s.learned for s in after] == [False, False, True, True, True, True]  # (the loop delay)
    # in view: played while the error is small, given up on the frame it grows past yield_px
    frames = ([(k, True, 5.0) for k in range(start - 2, start + 10)]
              + [(k, True, 40.0) for k in range(start + 10, start + 14)])
    steps = _played(protos, frames)
    assert [s.kind for s in steps] == ["position"] * 2 + ["velocity"] * 10 + ["position"] * 4
    assert [s.u_nn for s in steps[2:12]] == values[:10]
    # the next gesture appears before the prototype's frame: it never plays
    frames = ([(k, False, 0.0) for k in range(end + 1, start - 3)]
              + [(k, True, 40.0) for k in range(start - 3, start + 5)])
    assert all(s.kind == "hold" for s in _played(protos, frames)[:-8])
    assert [s.kind for s in _played(protos, frames)[-8:]] == ["position"] * 8


def test_a_target_held_still_for_long_becomes_a_known_episode_whose_hold_gates_learning():
    """A stimulus that never blanks is cut into episodes (the first after 4 s, then every
    second). A still target's first episodes are near no episode the memory knows (the
    gestures near them ended by a blank), so they are learned, not answered; once they are a
    class of their own, each next one is answered by its hold (rates near zero), under which
    the controllers do not learn:
    fixation stops wearing down what the gestures taught (their weight decay); a target
    that starts to move takes the head back from the hold (``yield_px``)."""
    from memory_synth import still

    core, _ = trained(60)
    gesture_classes = set(core.map.classes)
    frames = still(120 + 30 * 40, start=10_000)
    answers, playing_until = [], -1
    for f in frames:
        a = core.add(dataclasses.replace(f, playback=f.frame <= playing_until))
        if a is not None:
            answers.append(a)
            if a.prototypes:
                playing_until = a.prototypes[0].frame + len(a.prototypes[0].values) - 1
    assert [a.pattern.frames for a in answers] == [120] + [30] * 40
    answered = [i for i, a in enumerate(answers) if a.prototypes]
    assert answered and 3 <= answered[0] <= 10  # the first are learned, not answered...
    assert answered == list(range(answered[0], 41))  # ...then every one, without a gap:
    for a, b in zip(answered, answered[1:], strict=False):
        first, then = answers[a].prototypes[0], answers[b].prototypes[0]
        assert then.frame <= first.frame + len(first.values)  # each hold takes over before the last ends
        assert then.frame == answers[b].category.frame + 1 + core.params.episode_lead
    cls = answers[answered[0]].category.class_id
    assert cls not in gesture_classes and all(answers[i].category.class_id == cls for i in answered)
    hold = answers[answered[-1]].prototypes
    # a hold: over its second it moves no joint further than the commands' own noise (2e-4 rad)
    assert max(np.abs(np.cumsum(p.values) / 30).max() for p in hold) < 5e-4
    start = hold[0].frame
    steps = _played(hold, [(k, True, 0.5) for k in range(start - 3, start + 20)]
                    + [(k, True, 30.0) for k in range(start + 20, start + 25)])
    assert [s.kind for s in steps[3:23]] == ["velocity"] * 20 and not any(s.learned for s in steps[3:23])
    assert [s.kind for s in steps[23:]] == ["position"] * 5  # it moved: tracking again


def test_an_episode_answers_only_to_episodes():
    """A stretch with no blank, cut at 4 s, whose pattern is that of a known gesture (a
    horizontal sweep drawn out over the 4 s) is near that gesture's class, but no gesture of
    the repertoire goes on without a blank: it is not answered by the gesture's motion. The
    same sweep between blanks is a gesture, and is."""
    from memory_synth import sweep

    core, _ = trained(60)
    core.set_mode("recall")

    def blank(after: int) -> list:
        return [dataclasses.replace(f, seen=False) for f in sweep("horizontal", 10, start=after)]

    answers = [a for a in (core.add(f) for f in sweep("horizontal", 120, start=10_000) + blank(10_120)
                           + sweep("horizontal", 75, start=20_000) + blank(20_075)) if a is not None]
    episode, gesture = answers
    assert episode.pattern.frames == 120 and gesture.pattern.frames == 75
    known = core.map.identify(episode.pattern.vector)
    assert known.class_id == gesture.category.class_id and known.membership >= 0.8  # the map's own vote
    assert episode.pattern is not None and core.kin_membership(episode.pattern.vector, known.class_id, "onset") == 0.0
    assert not episode.prototypes and not episode.category.reproduce
    assert gesture.prototypes and gesture.category.reproduce


def test_a_target_moving_without_a_blank_is_tracked_not_answered_by_a_class_average():
    """A stretch with no blank of a target that moves (a sweep, again and again, for 25 s)
    is cut into episodes at every phase of its motion. The episodes that recognise one
    moved apart by degrees, so the class's average motion played open loop would leave the
    target: none is answered, and the controllers go on tracking. A still target's episodes
    agree to a hundredth of a degree, and are answered (the test above)."""
    from memory_synth import still, sweep

    def spread(core: MemoryCore, answer) -> float | None:
        try:
            return core.disagreement_deg(answer.pattern.vector, answer.category.class_id, "episode")
        except ValueError:  # no episode among its voters yet
            return None

    core, _ = trained(60)
    moving = [f for c in range(8) for f in sweep("horizontal", 95, start=20_000 + 95 * c, seed=c)]
    answers, parts = [], []
    for f in moving:
        a = core.add(f)
        if a is not None:
            answers.append(a)
            parts.append(core.motor[-1].part)
    assert len(answers) >= 20 and parts.count("episode") >= 20
    assert not any(a.prototypes for a in answers)  # none answered...
    spreads = [spread(core, a) for a, part in zip(answers, parts, strict=True)
               if part == "episode" and a.category.class_id is not None]
    known = [s for s in spreads if s is not None]
    assert len(known) >= 10 and min(known[2:]) > core.params.agree_deg  # ...because its voters disagree
    held, _ = trained(60)
    for f in still(120 + 30 * 14, start=10_000):
        last = held.add(f)
    assert last is not None and last.prototypes  # a still target's last episode is answered...
    assert spread(held, last) is not None and spread(held, last) < 0.05  # ...its voters agree
