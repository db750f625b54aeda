"""The oracle's exact model is the head description it is given (the plant's)."""

from __future__ import annotations

from pathlib import Path

from escher.service import build_parser
from escher.services.optics import HeadDescription, load_head
from escher.services.oracle import service as oracle_service

HEADS = Path(__file__).resolve().parents[2] / "deploy" / "heads"


def test_the_oracle_solves_with_the_head_files_lens_and_kinematics():
    parse = build_parser("oracle", oracle_service).parse_args
    default = oracle_service.core_from_args(parse(["--joint", "vergence_right"]))
    assert default.gaze.lens == HeadDescription().lens and default.gaze.config == HeadDescription().head
    path = HEADS / "small_fast.yaml"
    core = oracle_service.core_from_args(parse(["--joint", "vergence_right", "--head-file", str(path)]))
    variant = load_head(path)
    assert core.gaze.lens == variant.lens and core.gaze.config == variant.head
    # The same pixels mean another target to another head: another command.
    q = dict(variant.head.initial_q)
    pixels = {"left": (300.0, 239.5), "right": (280.0, 239.5)}
    assert core.gaze.solve(pixels, q)["vergence_right"] != default.gaze.solve(pixels, q)["vergence_right"]
