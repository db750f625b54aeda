"""The oracle baseline: one joint's gaze controller with the exact lens and kinematics.

This is the "preprogrammed" approach of the paper's §3.1, for comparison only: it
back-projects the target's pixels through the exact lens inverse and the head's
forward kinematics, triangulates, and commands its joint to the closed-form solution
(:class:`escher.services.oracle.gaze.OracleGaze`). It runs as ``oracle-<joint>``, a
lockstep participant like a learning controller, under the same 50 ms delay, so every
experiment has a reference of what perfect calibration achieves. Nothing learned
reads it.

Input: vision's target observations (``--input vision``, the learners' own signals)
or the plant's ground-truth pixels (``--input truth``: perfect perception too).

Aim: ``--predict none`` (default) aims at where the target was in the frame answered,
so under the loop's delay it lags a moving target. ``--predict velocity`` or
``acceleration`` is the delay-compensated oracle (:mod:`.predict`): it aims where a
constant-velocity or constant-acceleration fit of the last ``--predict-frames``
triangulated points puts the target ``--predict-lead`` frames later (default 2: the
frame that first shows the command's effect).

Model: ESCHeR's lens and head, or those of the head description ``--head-file`` names
(deploy/heads/): give it the plant's, so the oracle stays the exact reference.
"""

from __future__ import annotations

import argparse
from typing import Literal

from pydantic import Field, ValidationError

from escher.errors import ConfigError
from escher.lockstep import FrameAssembler, declare_participant
from escher.node import Node
from escher.params import Params, add_flags, changed, from_flags
from escher.schemas import keys
from escher.schemas.messages import (
    EYES,
    JOINTS,
    GroundTruth,
    JointCommand,
    JointName,
    JointState,
    TargetObservation,
)
from escher.services.optics.description import HeadDescription, load_head
from escher.services.oracle.gaze import OracleGaze

from .predict import DEFAULT_FRAMES, PREDICTORS, TargetPredictor

Predictor = Literal["none", "velocity", "acceleration"]  # the keys of PREDICTORS


class OracleJoint:
    """Pure core: gathers one frame's inputs, answers with this joint's command."""

    def __init__(self, joint: str, pan_share: float = 0.5, predict: str = "none",
                 predict_frames: int | None = None, predict_lead: float = 2.0,
                 predict_jump_m: float = 0.1, head: HeadDescription | None = None) -> None:
        if joint not in JOINTS:
            raise ValueError(f"unknown joint {joint!r}; expected one of {JOINTS}")
        if predict not in PREDICTORS:
            raise ValueError(f"unknown predictor {predict!r}; expected one of {list(PREDICTORS)}")
        self.joint = joint
        self.head = head or HeadDescription()
        self.gaze = OracleGaze(self.head.lens, self.head.head, pan_share=pan_share)
        order = PREDICTORS[predict]
        self.predict = predict
        self.predictor = (None if order is None
                          else TargetPredictor(order, predict_frames, predict_lead, predict_jump_m))
        self._frames = FrameAssembler(("state", *EYES))

    def on_joints(self, state: JointState) -> JointCommand | None:
        return self._answer(self._frames.add(state.frame, "state", state))

    def on_observation(self, obs: TargetObservation) -> JointCommand | None:
        return self._answer(self._frames.add(obs.frame, obs.eye, obs))

    def on_truth(self, truth: GroundTruth) -> JointCommand | None:
        missing = [j for j in JOINTS if j not in truth.joints]
        if missing:  # the schema allows it (a real head has no truth); the oracle needs them
            raise ValueError(f"ground truth of frame {truth.frame} lacks the joint angles {missing}")
        q: dict[str, float] = {j: v for j, v in truth.joints.items()}
        pixels = {eye: (truth.eyes[eye].pixel if eye in truth.eyes else None) for eye in EYES}
        return self._command(truth.frame, truth.t, pixels, q)

    def _answer(self, parts: dict[str, object] | None) -> JointCommand | None:
        if parts is None:
            return None
        state = parts["state"]
        assert isinstance(state, JointState)
        pixels = {}
        for eye in EYES:
            obs = parts[eye]
            assert isinstance(obs, TargetObservation)
            pixels[eye] = obs.centroid if obs.seen else None
        return self._command(state.frame, state.t, pixels, {j: r.q for j, r in state.joints.items()})

    def _command(self, frame: int, t: float, pixels: dict, q: dict[str, float]) -> JointCommand:
        if self.predictor is None:
            solution = self.gaze.solve(pixels, q)
        else:
            aim = self.predictor.update(frame, self.gaze.target_point(pixels, q),
                                        binocular=all(pixels[eye] is not None for eye in EYES))
            solution = None if aim is None else self.gaze.solve_point(aim, q)
        if solution is None:
            return JointCommand(t=t, frame=frame, joint=self.joint, kind="hold", mode="oracle")
        return JointCommand(t=t, frame=frame, joint=self.joint, kind="position",
                            value=solution[self.joint], mode="oracle")


class OracleParams(Params):
    """The oracle's parameters, fixed at start (its flags): nothing is settable at run
    time and it has no modes, so a config set is refused by the model."""

    joint: JointName
    input: Literal["vision", "truth"] = Field(
        "vision", description="target pixels from vision or from the plant's ground truth")
    pan_share: float = Field(0.5, ge=0, le=1, description="share of the horizontal gaze shift taken by pan")
    predict: Predictor = Field(
        "none", description="aim at the target as seen (none) or as predicted over the loop delay by a "
                            "constant-velocity (velocity) or constant-acceleration (acceleration) fit")
    predict_frames: int | None = Field(
        None, ge=2, json_schema_extra={"unit": "frames"},
        description=f"frames of history the fit uses (>= 2 for velocity, >= 3 for acceleration; when not "
                    f"given {DEFAULT_FRAMES['velocity']} and {DEFAULT_FRAMES['acceleration']})")
    predict_lead: float = Field(
        2.0, ge=0, lt=1e6, json_schema_extra={"unit": "frames"},
        description="frames ahead of the answered frame to aim at (a command's effect first shows 2 "
                    "frames ahead)")
    predict_jump: float = Field(
        0.1, gt=0, json_schema_extra={"metavar": "METRES"},
        description="start the history over when the target lands this far (m) from its prediction")


PARAMS = OracleParams  # (escher.check holds its config set refusals to it)

# OracleParams fields with a flag of their own (the joint's is --joint, required).
FLAGS = ("input", "pan_share", "predict", "predict_frames", "predict_lead", "predict_jump")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--joint", required=True, choices=JOINTS)
    parser.add_argument("--head-file", metavar="FILE",
                        help="head description of the exact model (YAML or JSON; see deploy/heads/): "
                             "the plant's; default: ESCHeR's")
    add_flags(parser, OracleParams, FLAGS, defaults=True)


def params_from_args(args: argparse.Namespace) -> OracleParams:
    try:
        return OracleParams.model_validate({"joint": args.joint, **from_flags(args, FLAGS)})
    except ValidationError as exc:
        raise ConfigError("; ".join(e["msg"].removeprefix("Value error, ") for e in exc.errors())) from None


def core_from_args(args: argparse.Namespace) -> OracleJoint:
    """The core the flags describe; ConfigError (one line) for a combination they refuse."""
    head = load_head(args.head_file) if args.head_file else None
    p = params_from_args(args)
    try:
        return OracleJoint(p.joint, p.pan_share, p.predict, p.predict_frames, p.predict_lead, p.predict_jump, head)
    except ValueError as exc:
        raise ConfigError(str(exc)) from None


def check_arguments(args: argparse.Namespace) -> None:
    """Before the bus opens: flags the core refuses, or a head file it cannot use, are one line (exit 2)."""
    core_from_args(args)


def run(node: Node, args: argparse.Namespace) -> int:
    params = params_from_args(args)
    core = core_from_args(args)
    out = node.publisher(keys.command(params.joint), JointCommand)

    def send(cmd: JointCommand | None) -> None:
        if cmd is not None:
            out.put(cmd)

    if params.input == "truth":
        node.subscribe(keys.TRUTH, GroundTruth, lambda m: send(core.on_truth(m)))
    else:
        node.subscribe(keys.JOINTS, JointState, lambda m: send(core.on_joints(m)))
        for eye in EYES:
            node.subscribe(keys.target(eye), TargetObservation, lambda m: send(core.on_observation(m)))
    def refuse(mode: str | None, changes: dict) -> None:
        changed(params, mode, changes, "the oracle")  # (nothing is settable: always refused)

    node.serve_config(lambda: ("oracle", {"input": params.input, "pan_share": core.gaze.pan_share,
                                          **_predict_config(core)}), refuse)
    declare_participant(node, params.joint)
    node.ready()
    node.spin()
    return 0


def _predict_config(core: OracleJoint) -> dict:
    p = core.predictor
    if p is None:
        return {"predict": "none"}
    return {"predict": core.predict, "predict_frames": p.frames, "predict_lead": p.lead,
            "predict_jump_m": p.jump_m, "predict_resets": p.resets}

