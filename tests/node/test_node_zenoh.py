"""The node runtime over real Zenoh, with services in real processes."""

from __future__ import annotations

import signal
import subprocess
import threading
import time

from escher_support import escher_command, wait_for_token

from escher.node import Node, query_config
from escher.schemas import codec
from escher.schemas.messages import ConfigRequest, JointCommand, JointState


def test_malformed_payload_over_zenoh(router):
    sink_bus, src = router.client(), router.client()
    node = Node("sink", router.head, sink_bus)
    got = []
    node.subscribe("joint/pan/command", JointCommand, got.append)
    try:
        key = node.key("joint/pan/command")
        cmd = JointCommand(t=0, frame=0, joint="pan", kind="velocity", value=0.2)
        # Subscriptions propagate through the router asynchronously: publish until heard.
        deadline = time.monotonic() + 10
        while not got and time.monotonic() < deadline:
            src.put(key, codec.encode(cmd))
            node.spin_once(0.05)
        assert got, "no valid message arrived"
        src.put(key, b'{"schema":"escher.JointCommand","version":1}')
        src.put(key, b"\x00\x01\x02")
        src.put(key, codec.encode(cmd.model_copy(update={"frame": 7})))
        assert node.spin(lambda: any(m.frame == 7 for m in got), timeout=10)
        assert node.stats.dropped[key] == 2
    finally:
        node.close()
        src.close()


def test_service_process_liveliness_config_and_sigterm(router):
    proc = subprocess.Popen(
        escher_command("run", "demo-controller", "--joint", "tilt"),
        env=router.env(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, start_new_session=True,
    )
    bus = router.client()
    token = f"escher/{router.head}/alive/demo-controller-tilt"
    try:
        assert wait_for_token(bus, token), "service never became ready"
        reply = query_config(bus, router.head, "demo-controller-tilt")
        assert reply.ok and reply.params == {"gain": 1.0}
        reply = query_config(bus, router.head, "demo-controller-tilt",
                             ConfigRequest(op="set", params={"gain": 0.5}))
        assert reply.ok and reply.params == {"gain": 0.5}
        reply = query_config(bus, router.head, "demo-controller-tilt",
                             ConfigRequest(op="set", params={"gain": "high"}))
        assert not reply.ok and "gain" in reply.error
        gone = threading.Event()
        bus.watch_liveliness(token, lambda k, alive: gone.set() if not alive else None, history=False)
        t0 = time.monotonic()
        proc.send_signal(signal.SIGTERM)
        proc.wait(5)
        assert time.monotonic() - t0 < 1.0, "shutdown took longer than a second"
        assert proc.returncode == 0
        assert gone.wait(5)
        assert bus.alive(token) == []
    finally:
        if proc.poll() is None:
            proc.kill()
        bus.close()


def test_sigkill_withdraws_token(router):
    proc = subprocess.Popen(
        escher_command("run", "demo-controller", "--joint", "pan"),
        env=router.env(), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True,
    )
    bus = router.client()
    token = f"escher/{router.head}/alive/demo-controller-pan"
    try:
        assert wait_for_token(bus, token)
        proc.kill()
        proc.wait(5)
        assert wait_for_token(bus, token, alive=False, timeout=10)
    finally:
        bus.close()


def test_demo_services_exchange_messages_in_lockstep(router):
    """The demo plant runs 30 frames against four controllers and exits 0."""
    env = router.env()
    controllers = [
        subprocess.Popen(escher_command("run", "demo-controller", "--joint", j), env=env,
                         stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
        for j in ("pan", "tilt", "vergence_left", "vergence_right")
    ]
    bus = router.client()
    states = []
    handle = bus.subscribe(f"escher/{router.head}/plant/joints",
                           lambda k, p: states.append(codec.decode(p, JointState)))
    try:
        plant = subprocess.run(escher_command("run", "demo-plant", "--frames", "30"), env=env,
                               capture_output=True, text=True, timeout=60)
        assert plant.returncode == 0, plant.stdout + plant.stderr
        assert "30 frames in lockstep, 0 missed" in plant.stdout
        assert [s.frame for s in states] == list(range(30))
    finally:
        handle.undeclare()
        bus.close()
        for c in controllers:
            c.terminate()
        for c in controllers:
            c.wait(5)
