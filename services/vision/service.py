"""Vision service: target centroid, Lucas–Kanade flow and self-motion removal, per eye.

Subscribes ``<head>/plant/camera/<eye>`` and answers every frame on
``<head>/vision/<eye>/target`` with a :class:`TargetObservation` carrying the
frame's own index and time, so the lockstep plant and the controllers can match
answers to frames. The work is :class:`escher.services.vision.core.VisionCore`
(one per eye); this adapter only wires it to the node.

Uses the lens curve as the optics' datasheet (to turn features into rays and remove
self-motion through the nonlinear lens); publishes pixels only, plus ``error_deg``
for display and scoring. The datasheet is ESCHeR's lens, or the lens of the head
description ``--head-file`` names (deploy/heads/): it may differ from the plant's real
lens, as a real datasheet does (the robustness runs put it off by up to 20 %).

One process per head by default (``--eye both``): vision costs ~1.5 ms per eye, so
one process keeps up with both eyes at many times real time, and it halves the frame
traffic and the processes a lockstep frame waits on. ``--eye left`` / ``--eye right``
run one eye per process (service name ``vision-<eye>``) when a deployment wants the
eyes on two cores or two hosts.

A frame the core refuses (empty, header and buffer disagree, wrong size) is dropped,
counted per key (``dropped`` in the config reply) and logged at most once a second
by the node; the next good frame is processed normally. Setting any parameter
through the config queryable rebuilds the cores, so the flow state starts afresh.
"""

from __future__ import annotations

import argparse
import json

import cv2

from escher.errors import ConfigError
from escher.node import Node, Publisher
from escher.schemas import keys
from escher.schemas.messages import EYES, Frame, Scalar, TargetObservation
from escher.services.optics.description import load_head
from escher.services.optics.lens import LensModel
from escher.services.vision.core import VisionConfig, VisionCore


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--eye", choices=[*EYES, "both"], default="both",
                        help="which eye(s) this process serves (default both)")
    parser.add_argument("--latest-only", action="store_true",
                        help="keep only the newest unprocessed frame per eye (realtime clock)")
    parser.add_argument("--frames", type=int, default=0, metavar="N",
                        help="exit after answering N frames (0: run until stopped)")
    parser.add_argument("--cv-threads", type=int, default=1, metavar="N",
                        help="OpenCV worker threads (default 1: the plant and controllers share the cores)")
    parser.add_argument("--head-file", metavar="FILE",
                        help="head description whose lens is vision's datasheet (YAML or JSON; see "
                             "deploy/heads/); default: ESCHeR's lens")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help=f"initial parameter, repeatable; known: {', '.join(VisionConfig.model_fields)}")


PARAMS = VisionConfig  # every field settable, no modes (escher.check holds its refusals to it)


def parse_settings(items: list[str]) -> dict[str, Scalar]:
    """``KEY=VALUE`` strings to parameters (values read as JSON when they parse, else text)."""
    out: dict[str, Scalar] = {}
    for item in items:
        key, sep, text = item.partition("=")
        if not sep or not key:
            raise ValueError(f"expected KEY=VALUE, got {item!r}")
        try:
            value = json.loads(text)
        except json.JSONDecodeError:
            value = text
        if not isinstance(value, (bool, int, float, str)):
            raise ValueError(f"{key}: expected a number, boolean or text, got {text!r}")
        out[key] = value
    return out


class Vision:
    """The service's state: one core per served eye, rebuilt when the config changes."""

    def __init__(self, eyes: tuple[str, ...], config: VisionConfig, datasheet: LensModel | None = None) -> None:
        self.eyes = eyes
        self.config = config
        self.datasheet = datasheet or LensModel()
        self.answered = 0
        self.cores = self._build()

    def _build(self) -> dict[str, VisionCore]:
        lens = self.config.lens(self.datasheet)
        return {eye: VisionCore(eye, self.config, lens) for eye in self.eyes}

    def get(self) -> tuple[str | None, dict[str, Scalar]]:
        return None, self.config.params()

    def set(self, mode: str | None, params: dict[str, Scalar]) -> None:
        """Apply new parameters (ValueError refuses them, leaving everything unchanged)."""
        if mode is not None:
            raise ValueError(f"vision has no modes; got mode {mode!r} (set parameters only)")
        self.config = self.config.updated(params)
        self.cores = self._build()


def datasheet_from_args(args: argparse.Namespace) -> LensModel:
    """Vision's datasheet lens: the lens of ``--head-file``'s description, else ESCHeR's."""
    return load_head(args.head_file).lens if args.head_file else LensModel()


def check_arguments(args: argparse.Namespace) -> None:
    """Before the bus opens: a head file that cannot be used is one line (exit 2)."""
    datasheet_from_args(args)


def run(node: Node, args: argparse.Namespace) -> int:
    eyes = EYES if args.eye == "both" else (args.eye,)
    cv2.setNumThreads(args.cv_threads)
    datasheet = datasheet_from_args(args)
    try:
        config = VisionConfig(width=datasheet.width, height=datasheet.height).updated(parse_settings(args.set))
        vision = Vision(eyes, config, datasheet)
    except ValueError as exc:
        raise ConfigError(f"--set: {exc}") from exc

    def answer(eye: str, out: Publisher[TargetObservation]) -> None:
        def on_frame(frame: Frame) -> None:
            out.put(vision.cores[eye].process(frame))  # BadFrame (a ValueError): counted by the node
            vision.answered += 1

        node.subscribe(keys.camera(eye), Frame, on_frame, latest_only=args.latest_only)

    for eye in eyes:
        answer(eye, node.publisher(keys.target(eye), TargetObservation))
    node.serve_config(vision.get, vision.set)
    node.ready()
    node.log.info("vision up for %s eye(s), %dx%d frames", "/".join(eyes),
                  vision.config.width, vision.config.height)
    bounded = args.frames > 0
    node.spin(until=(lambda: vision.answered >= args.frames) if bounded else None)
    for eye, core in vision.cores.items():
        node.log.info("%s eye: %d frames answered, refused %s", eye, core.processed,
                      dict(core.rejected) or "none")
    return 0
