"""The FEL service adapter on the in-memory bus: frames in, commands and diagnostics out."""

from __future__ import annotations

import argparse
import threading

import pytest
from escher_support import wait_for_token

from escher.bus import MemoryBus
from escher.node import Node, query_config
from escher.schemas import codec
from escher.schemas.messages import (
    ConfigRequest,
    FelDiagnostics,
    JointCommand,
    JointReading,
    JointState,
    TargetObservation,
)
from escher.services.fel import service as fel_service
from escher.services.fel.core import FelController, FelParams, last_good


def args_for(joint: str, tmp_path, **overrides) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    fel_service.add_arguments(parser)
    args = parser.parse_args(["--joint", joint, "--checkpoint", str(tmp_path / f"{joint}.npz")])
    for k, v in overrides.items():
        setattr(args, k, v)
    return args


def state(frame: int) -> JointState:
    return JointState(t=frame / 30, frame=frame,
                      joints={j: JointReading(q=0.0, qdot=0.0) for j in
                              ("pan", "tilt", "vergence_left", "vergence_right")})


def obs(frame: int, eye: str, ex: float) -> TargetObservation:
    return TargetObservation(t=frame / 30, frame=frame, eye=eye, seen=True, centroid=(239.5 + ex, 239.5),
                             error=(ex, 0.0))


def test_pan_answers_each_frame_once_both_eyes_gathered(tmp_path):
    net = MemoryBus()
    node = Node("fel-pan", "h", net.attach())
    plant = net.attach()
    commands: list[JointCommand] = []
    diags: list[FelDiagnostics] = []
    plant.subscribe("escher/h/joint/pan/command", lambda k, p: commands.append(codec.decode(p, JointCommand)))
    plant.subscribe("escher/h/joint/pan/diagnostics", lambda k, p: diags.append(codec.decode(p, FelDiagnostics)))
    args = args_for("pan", tmp_path, mode="linear", checkpoint_every=0.05)
    thread = threading.Thread(target=fel_service.run, args=(node, args))
    thread.start()
    try:
        assert wait_for_token(plant, "escher/h/alive/fel-pan", timeout=10)
        assert query_config(plant, "h", "fel-pan").mode == "linear"
        for k in range(3):
            plant.put("escher/h/plant/joints", codec.encode(state(k)))
            plant.put("escher/h/vision/left/target", codec.encode(obs(k, "left", 100.0)))
            plant.put("escher/h/vision/left/target", codec.encode(obs(k, "left", 100.0)))  # duplicate
            plant.put("escher/h/vision/right/target", codec.encode(obs(k, "right", 60.0)))
        # The config query is handled after the frames queued before it: a barrier.
        reply = query_config(plant, "h", "fel-pan", ConfigRequest(op="set", mode="adaptive"))
        assert reply.ok and reply.mode == "adaptive"
        reply = query_config(plant, "h", "fel-pan", ConfigRequest(op="set", params={"hidden": 4}))
        assert not reply.ok and "cannot change" in reply.error
    finally:
        node.request_stop()
        thread.join(5)
    assert [c.frame for c in commands] == [0, 1, 2]
    assert commands[0].u_fb == -3e-4 * 80.0  # the mean horizontal error of both eyes
    assert [d.frame for d in diags] == [0, 1, 2]
    assert (tmp_path / "pan.npz").is_file()


def test_restart_restores_the_checkpoint(tmp_path):
    net = MemoryBus()
    args = args_for("vergence_left", tmp_path, mode="adaptive")
    first = Node("fel-vergence_left", "h", net.attach())
    thread = threading.Thread(target=fel_service.run, args=(first, args))
    thread.start()
    plant = net.attach()
    assert wait_for_token(plant, "escher/h/alive/fel-vergence_left", timeout=10)
    for k in range(40):
        plant.put("escher/h/plant/joints", codec.encode(state(k)))
        plant.put("escher/h/vision/left/target", codec.encode(obs(k, "left", 50.0)))
    updates = query_config(plant, "h", "fel-vergence_left").params["updates"]
    first.request_stop()
    thread.join(5)
    first.close()  # what the service runner does on exit
    assert updates > 0
    second = Node("fel-vergence_left", "h", net.attach())
    thread = threading.Thread(target=fel_service.run, args=(second, args))
    thread.start()
    try:
        assert wait_for_token(plant, "escher/h/alive/fel-vergence_left", timeout=10)
        assert query_config(plant, "h", "fel-vergence_left").params["updates"] == updates
    finally:
        second.request_stop()
        thread.join(5)


def test_flags_reach_the_controller_parameters(tmp_path):
    args = args_for("pan", tmp_path)
    assert fel_service.params_from_args(args).efference_copy is True
    parser = argparse.ArgumentParser()
    fel_service.add_arguments(parser)
    args = parser.parse_args(["--joint", "pan", "--no-efference-copy", "--weight-decay", "1e-3",
                              "--schedule", "held@0,adaptive@30"])
    params = fel_service.params_from_args(args)
    assert params.efference_copy is False and params.weight_decay == 1e-3
    assert args.schedule == [(0, "held"), (30, "adaptive")]


def test_a_corrupt_checkpoint_does_not_stop_the_controller(tmp_path, caplog):
    """It logs one line naming the file, sets it aside and answers from its last good copy."""
    args = args_for("pan", tmp_path, mode="adaptive")
    path = tmp_path / "pan.npz"
    good = FelController(FelParams(joint="pan"))
    good.net.updates = 7  # recognisable
    good.save(last_good(path))
    path.write_bytes(b"PK\x03\x04 half a zip")
    net = MemoryBus()
    node = Node("fel-pan", "h", net.attach())
    plant = net.attach()
    thread = threading.Thread(target=fel_service.run, args=(node, args))
    thread.start()
    try:
        assert wait_for_token(plant, "escher/h/alive/fel-pan", timeout=10)
        assert query_config(plant, "h", "fel-pan").params["restored_updates"] == 7
    finally:
        node.request_stop()
        thread.join(5)
    lines = [r.getMessage() for r in caplog.records if r.levelname == "ERROR"]
    assert any(str(path) in line and "unusable" in line for line in lines), lines
    assert (tmp_path / "pan.npz.corrupt").is_file() and path.is_file()


def test_flags_no_controller_can_run_with_are_one_line():
    from escher.errors import ConfigError
    from escher.services.fel.service import add_arguments, params_from_args

    parser = argparse.ArgumentParser()
    add_arguments(parser)
    args = parser.parse_args(["--joint", "tilt", "--learner", "radial", "--control", "velocity"])
    with pytest.raises(ConfigError, match="position commands only") as caught:
        params_from_args(args)
    assert "\n" not in str(caught.value)
