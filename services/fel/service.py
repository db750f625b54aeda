"""A joint's feedback-error-learning controller as a process: ``fel-<joint>``.

Subscribes to its eyes' target observations, the plant's joint state (it reads only
its own joint) and memory prototypes for its joint; publishes its joint's command and
diagnostics every frame. It never hears the other controllers: coordination comes
through the body. Weights are checkpointed atomically every ``--checkpoint-every``
seconds and on shutdown, and restored on start, so a restarted controller keeps what
it learned (delete the checkpoint to start from scratch); the config reply's
``restored_updates`` says how many learning updates the start brought back (0: none).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from pydantic import ValidationError

from escher.argtypes import positive_seconds
from escher.errors import ConfigError
from escher.lockstep import declare_participant
from escher.node import Node
from escher.params import add_flags, check_mode, from_flags, updated
from escher.schemas import keys
from escher.schemas.messages import (
    JOINTS,
    ControllerMode,
    FelDiagnostics,
    JointCommand,
    JointName,
    JointState,
    Prototype,
    TargetObservation,
)
from escher.spec import state_dir

from .core import CheckpointError, FelController, FelParams, Step
from .signals import FrameGather
from .spec import SPEC


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--joint", required=True, choices=JOINTS)
    parser.add_argument("--mode", choices=FelParams.modes, default="adaptive")
    parser.add_argument("--control", choices=["position", "velocity"], default="position")
    # The model's own flags: type, bounds, choices, help and default come from FelParams.
    add_flags(parser, FelParams, FLAGS, flags={"radial_predict": "--predict", "radial_credit_once": "--credit-once"})
    parser.add_argument("--schedule", type=_schedule, default=[], metavar="MODE@FRAME[,...]",
                        help="mode changes at given frames, e.g. adaptive@600 (freeze, then release)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--checkpoint", metavar="FILE",
                        help="weights file (default .escher/checkpoints/<head>/fel-<joint>.npz; 'none' disables)")
    parser.add_argument("--checkpoint-every", type=positive_seconds, default=1.0,
                        help="wall seconds between checkpoints (a save takes about 1 ms)")


PARAMS = FelParams  # (escher.check holds its config set refusals to it)

# FelParams fields with a flag of their own (the rest keep the model's defaults; the
# settable ones change at run time through the config queryable).
FLAGS = ("gain", "learning_rate", "hidden", "weight_decay", "delay_frames", "efference_copy", "learner",
         "radial_predict", "radial_credit_once", "playback_reflex")


def _schedule(text: str) -> list[tuple[int, str]]:
    changes: list[tuple[int, str]] = []
    for item in filter(None, (part.strip() for part in text.split(","))):
        mode, sep, frame = item.partition("@")
        try:
            if not sep or not frame.isdigit():
                raise ValueError("not MODE@FRAME")
            check_mode(FelParams, mode, "the controller")
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"expected MODE@FRAME with MODE one of {list(FelParams.modes)}, got {item!r}") from None
        changes.append((int(frame), mode))
    return changes


def params_from_args(args: argparse.Namespace) -> FelParams:
    values: dict[str, object] = {"joint": args.joint, "control": args.control, "seed": args.seed}
    values.update(from_flags(args, FLAGS))
    try:
        return FelParams.model_validate(values)
    except ValidationError as exc:  # a combination of flags no controller can run with
        raise ConfigError("; ".join(e["msg"].removeprefix("Value error, ") for e in exc.errors())) from exc


def checkpoint_path(args: argparse.Namespace, head: str) -> Path | None:
    if args.checkpoint == "none":
        return None
    if args.checkpoint:
        return Path(args.checkpoint)
    return state_dir() / str(SPEC.state_file(head, args.joint))


def run(node: Node, args: argparse.Namespace) -> int:
    controller = FelController(params_from_args(args), mode=args.mode)
    path = checkpoint_path(args, node.head)
    if path is not None:
        for problem in controller.restore(path):  # a bad file is set aside, never a crash
            node.log.error("%s", problem)
        if controller.net.updates:
            node.log.info("restored %s (%d updates, mode %s)", path, controller.net.updates, controller.mode)
        else:
            node.log.info("no checkpoint at %s: starting from initial weights", path)
    restored = controller.net.updates  # what a restart brought back (0: started afresh)
    controller.schedule(args.schedule)
    gather = FrameGather(args.joint)
    command = node.publisher(keys.command(args.joint), JointCommand)
    diagnostics = node.publisher(keys.diagnostics(args.joint), FelDiagnostics)

    def answer(inp) -> None:
        if inp is None:
            return
        step = controller.step(inp)
        command.put(_command(args.joint, inp.t, step, controller.mode))
        diagnostics.put(_diagnostics(args.joint, inp.t, step, controller))

    def set_config(mode: str | None, params: dict) -> None:
        # Each checked once, before anything changes: the parameters against the model and
        # what is settable, the mode by the controller.
        new = updated(controller.params, params, FelParams.settable)
        if mode is not None:
            controller.set_mode(mode)
        controller.params = new

    node.subscribe(keys.JOINTS, JointState, lambda m: answer(gather.add_state(m)))
    for eye in gather.eyes:
        node.subscribe(keys.target(eye), TargetObservation, lambda m: answer(gather.add_observation(m)))
    node.subscribe(keys.prototype(args.joint), Prototype, controller.play)
    node.serve_config(lambda: (controller.mode, {**controller.config(), "restored_updates": restored,
                                                 **gather.counts()}),
                      set_config)
    declare_participant(node, args.joint)
    if path is not None:
        def checkpoint() -> None:
            _save(node, controller, path)

        node.every(args.checkpoint_every, checkpoint)
    node.ready()
    try:
        node.spin()
    finally:
        if path is not None and _save(node, controller, path):
            node.log.info("saved %s (%d updates)", path, controller.net.updates)
    return 0


def _save(node: Node, controller: FelController, path: Path) -> bool:
    try:
        controller.save(path)
        return True
    except CheckpointError as exc:  # the file on disk stays as it was
        node.log.error("%s", exc)
        return False


def _command(joint: JointName, t: float, step: Step, mode: ControllerMode) -> JointCommand:
    return JointCommand(t=t, frame=step.frame, joint=joint, kind=step.kind, value=step.value,
                        u_fb=step.u_fb, u_nn=step.u_nn, mode=mode)


def _diagnostics(joint: JointName, t: float, step: Step, controller: FelController) -> FelDiagnostics:
    return FelDiagnostics(
        t=t, frame=step.frame, joint=joint, mode=controller.mode, signal=step.signal,
        u_fb=step.u_fb, u_nn=step.u_nn, dominance=min(1.0, max(0.0, step.dominance)),
        weight_norm=controller.net.weight_norm(), learning_rate=controller.params.learning_rate,
        learning=step.learned,
    )
