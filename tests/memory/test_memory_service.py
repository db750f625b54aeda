"""The memory service's real run() on the in-memory bus: frames in, categories and prototypes out."""

from __future__ import annotations

import argparse
import threading

from escher.bus import MemoryBus
from escher.node import Node, query_config
from escher.schemas import codec
from escher.schemas.messages import Category, ConfigRequest, JointCommand, Prototype, TargetObservation
from escher.services.memory import service as memory_service

from escher_support import wait_for_token
from memory_synth import stream


def args_for(tmp_path, *extra: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    memory_service.add_arguments(parser)
    return parser.parse_args(["--state", str(tmp_path / "memory.npz"), *extra])


def publish(bus, frames) -> None:
    for f in frames:
        for i, eye in enumerate(("left", "right")):
            fx, fy = f.flow[2 * i], f.flow[2 * i + 1]
            bus.put(f"escher/h/vision/{eye}/target", codec.encode(TargetObservation(
                t=f.t, frame=f.frame, eye=eye, seen=f.seen, centroid=(239.5, 239.5) if f.seen else None,
                target_flow=(fx, fy))))
        for joint, value in f.command.items():
            bus.put(f"escher/h/joint/{joint}/command", codec.encode(JointCommand(
                t=f.t, frame=f.frame, joint=joint, kind=f.kind[joint], value=value, mode="adaptive")))


def test_memory_service_categorises_reproduces_and_restores(tmp_path):
    net = MemoryBus()
    plant = net.attach()
    cats: list[Category] = []
    protos: list[Prototype] = []
    plant.subscribe("escher/h/memory/category", lambda k, p: cats.append(codec.decode(p, Category)))
    plant.subscribe("escher/h/memory/prototype/*", lambda k, p: protos.append(codec.decode(p, Prototype)))
    frames, truth = stream(30, seed=0)
    node = Node("memory", "h", net.attach())
    thread = threading.Thread(target=memory_service.run, args=(node, args_for(tmp_path)))
    thread.start()
    try:
        assert wait_for_token(plant, "escher/h/alive/memory", timeout=10)
        publish(plant, frames)
        reply = query_config(plant, "h", "memory")  # answered after the frames queued before it
        assert reply.ok and reply.mode == "full" and reply.params["gestures"] == 30
        assert not query_config(plant, "h", "memory", ConfigRequest(op="set", params={"rows": 3})).ok
        assert query_config(plant, "h", "memory", ConfigRequest(op="set", mode="recall")).mode == "recall"
    finally:
        node.request_stop()
        thread.join(5)
        node.close()
    assert [c.gesture for c in cats] == list(range(30))
    assert [c.frame for c in cats] == [end for _, end, _ in truth]
    assert protos and all(p.frame == c.frame + 13 for c in cats if c.reproduce for p in protos
                          if p.class_id == c.class_id and p.t == c.t)
    assert (tmp_path / "memory.npz").is_file()

    second = Node("memory", "h", net.attach())
    thread = threading.Thread(target=memory_service.run, args=(second, args_for(tmp_path, "--mode", "recall")))
    thread.start()
    try:
        assert wait_for_token(plant, "escher/h/alive/memory", timeout=10)
        params = query_config(plant, "h", "memory").params
        assert params["remembered"] == 30 and params["updates"] == 30
    finally:
        second.request_stop()
        thread.join(5)
        second.close()
