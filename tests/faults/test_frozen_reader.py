"""A reader that stops reading (not a lockstep participant) must not stall the plant, in
either clock: every publisher drops towards it instead of waiting (see
docs/ARCHITECTURE.md, "Congestion"), while the participants miss nothing."""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import threading
from pathlib import Path

import pytest
from escher_support import escher_command, poll_until, wait_for_token

from escher.bus import MemoryBus
from escher.errors import EscherError
from escher.node import Node, query_config
from escher.schemas import codec
from escher.schemas.messages import Clock
from escher.services.plant import service as plant_service

pytestmark = pytest.mark.system

FRAMES = 150  # two camera frames of ~300 KB each a frame: far more than any buffer holds
FROZEN = Path(__file__).with_name("frozen_reader.py")


def _start(argv: list[str], env: dict[str, str], **kw) -> subprocess.Popen:
    return subprocess.Popen(argv, env=env, start_new_session=True, **kw)


def _kill(procs: list[subprocess.Popen]) -> None:
    for p in procs:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)  # a stopped process dies of SIGKILL too
        p.wait(10)


@pytest.mark.parametrize("clock", ["lockstep", "realtime"])
def test_a_frozen_reader_does_not_stall_the_plant(router, clock):
    env, head = router.env(), router.head
    frozen_token = f"escher/{head}/alive/frozen-reader"
    procs: list[subprocess.Popen] = []
    bus = router.client()
    frames: list[int] = []
    try:
        frozen = _start([sys.executable, str(FROZEN), router.endpoint, f"escher/{head}/**", frozen_token],
                        env, stdout=subprocess.PIPE)
        procs.append(frozen)
        assert frozen.stdout.readline() == b"ready\n"
        assert wait_for_token(bus, frozen_token)
        os.killpg(frozen.pid, signal.SIGSTOP)
        procs += [_start(escher_command("run", "vision"), env, stderr=subprocess.DEVNULL),
                  _start(escher_command("run", "oracle", "--joint", "pan"), env, stderr=subprocess.DEVNULL)]
        assert wait_for_token(bus, f"escher/{head}/alive/vision")
        assert wait_for_token(bus, f"escher/{head}/lockstep/pan/oracle-pan")
        bus.subscribe(f"escher/{head}/clock", lambda k, p: frames.append(codec.decode(p, Clock).frame))
        plant = subprocess.run(escher_command("run", "plant", "--clock", clock, "--participants", "1",
                                              "--frames", str(FRAMES)),
                               env=env, capture_output=True, text=True, timeout=300)
        assert plant.returncode == 0, plant.stderr[-2000:]
        poll_until(lambda: frames and frames[-1] == FRAMES - 1, 10, "the last frame's clock")
        # The reader was there, stopped, all along: the router did not give up on it.
        assert bus.alive(frozen_token) and frozen.poll() is None
    finally:
        bus.close()
        _kill(procs)
    if clock == "lockstep":
        # Vision (two camera frames a frame) and the oracle missed nothing: every frame
        # was answered in time.
        assert f"stopped at frame {FRAMES}: 0 misses" in plant.stderr, plant.stderr[-2000:]
    assert frames == list(range(FRAMES)), "a reader that keeps up hears every frame"


def test_a_put_that_never_returns_does_not_stop_the_realtime_loop():
    """The realtime plant puts from a thread of its own: with one put stuck for good (a
    reader's callback that never returns, on the in-memory bus, which delivers inside
    the put), its loop still runs, answers queries, and counts the frames it could not
    publish."""
    net = MemoryBus()
    release = threading.Event()
    net.attach().subscribe("escher/h/plant/camera/left", lambda key, payload: release.wait())
    peer = net.attach()
    parser = argparse.ArgumentParser()
    plant_service.add_arguments(parser)
    args = parser.parse_args(["--clock", "realtime", "--stimulus", "fixed_light", "--frames", "90"])
    node = Node("plant", "h", net.attach())
    thread = threading.Thread(target=plant_service.run, args=(node, args))
    thread.start()
    try:
        assert wait_for_token(peer, "escher/h/alive/plant", timeout=30)
        params = poll_until(lambda: _unsent(peer), 30, "frames the plant could not publish")
        assert params["frame"] > 0
        later = poll_until(lambda: (p := _unsent(peer)) and p["frame"] > params["frame"] and p, 30,
                           "the loop to go on")
        assert later["unsent"] >= params["unsent"]
    finally:
        release.set()
        node.request_stop()
        thread.join(30)
    assert not thread.is_alive()


def _unsent(bus) -> dict | None:
    try:
        params = query_config(bus, "h", "plant", timeout=1.0).params
    except EscherError:  # the loop did not answer within the timeout
        return None
    return params if params["unsent"] > 0 else None
