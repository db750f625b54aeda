"""The recorder as a service: its real run() over the in-memory bus, a SIGKILLed
recorder process over Zenoh (every closed file complete, the open one readable by the
official reader up to its last full chunk), record and play through the CLI, and the
real plant recorded bit-exact."""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from escher_support import escher_command, poll_until, wait_for_token
from mcap.exceptions import EndOfFile
from mcap.reader import NonSeekingReader, make_reader
from recorder_samples import HEAD, frame, samples

from escher.bus import MemoryBus
from escher.node import Node, query_config
from escher.schemas import codec
from escher.services.recorder import service
from escher.services.recorder.read import Report, read_messages


def recorder_command(*args: str) -> list[str]:
    return [sys.executable, "-m", "escher.cli", *args]


def service_args(*argv: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    service.add_arguments(parser)
    return parser.parse_args(list(argv))


def wait_recorded(bus, head: str, name: str, n: int, timeout: float = 20.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if query_config(bus, head, name).params["messages"] >= n:
            return
        time.sleep(0.05)  # polling a counter that is still rising
    pytest.fail(f"the recorder did not record {n} messages within {timeout} s")


def test_the_service_records_over_the_memory_bus(tmp_path: Path):
    net = MemoryBus()
    node = Node("recorder", HEAD, net.attach())
    path = tmp_path / "m.mcap"
    items = samples()
    args = service_args("-o", str(path), "--keys", f"escher/{HEAD}/**", "--count", str(len(items)))
    result: dict[str, int] = {}
    thread = threading.Thread(target=lambda: result.setdefault("code", service.run(node, args)))
    thread.start()
    publisher = net.attach()
    assert wait_for_token(publisher, f"escher/{HEAD}/alive/recorder", timeout=10)
    publisher.put(f"escher/{HEAD}/junk", b"\x00garbage")
    publisher.put("escher/otherhead/clock", codec.encode(items[0][1]))  # outside --keys
    for key, message in items:
        publisher.put(key, codec.encode(message))
    thread.join(20)
    node.close()
    assert result == {"code": 0}
    assert node.stats.dropped == {f"escher/{HEAD}/junk": 1}
    report = Report(path)
    assert [(r.key, r.payload) for r in read_messages(path, report)] == \
        [(k, codec.encode(m)) for k, m in items]
    assert report.complete


def test_sigkill_loses_at_most_the_open_chunk(router, tmp_path: Path):
    name = "rec-kill"
    out = tmp_path / "k.mcap"
    proc = subprocess.Popen(
        recorder_command("record", "-o", str(out), "--chunk-size", "4000", "--max-bytes", "30000",
                         "--flush-interval", "0", "--name", name, f"escher/{router.head}/**"),
        env=router.env(), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True)
    bus = router.client()
    try:
        assert wait_for_token(bus, f"escher/{router.head}/alive/{name}")
        key = f"escher/{router.head}/plant/camera/left"
        sent = [codec.encode(frame("left", 0.05 * i, i)) for i in range(60)]
        for payload in sent:
            bus.put(key, payload)
        wait_recorded(bus, router.head, name, len(sent))
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(10)
    finally:
        bus.close()
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    files = sorted(tmp_path.glob("k_*.mcap"))
    assert len(files) >= 3
    recovered: list[bytes] = []
    for path in files[:-1]:  # closed files: complete, with index and summary
        with path.open("rb") as f:
            reader = make_reader(f)
            assert reader.get_summary() is not None
            assert len(list(reader.iter_messages())) > 0
        recovered += [r.payload for r in read_messages(path, Report(path))]
    # The open file has no summary: the seeking reader cannot use it, the official
    # stream reader reads it up to its last full chunk and then meets the end of file.
    last = files[-1]
    with last.open("rb") as f:
        official = []
        with pytest.raises(EndOfFile):
            for _, _channel, message in NonSeekingReader(f).iter_messages(log_time_order=False):
                official.append(message)
    report = Report(last)
    tail = [r.payload for r in read_messages(last, report)]
    assert len(official) // 2 == len(tail), "our reader and the official one agree"  # image + header
    recovered += tail
    assert not report.complete and "without a footer" in report.stopped
    assert recovered == sent[: len(recovered)], "what survives is an exact prefix"
    assert len(sent) - len(recovered) <= 2, f"lost {len(sent) - len(recovered)} frames, more than one chunk"


def test_record_and_play_through_the_cli(router, tmp_path: Path):
    head = router.head
    out = tmp_path / "cli.mcap"
    rec = subprocess.Popen(recorder_command("record", "-o", str(out), "--name", "rec-cli", f"escher/{head}/**"),
                           env=router.env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                           start_new_session=True, text=True)
    items = [(k.replace(f"escher/{HEAD}/", f"escher/{head}/"), codec.encode(m)) for k, m in samples()]
    bus = router.client()
    heard: list[tuple[str, bytes]] = []
    try:
        assert wait_for_token(bus, f"escher/{head}/alive/rec-cli")
        for key, payload in items:
            bus.put(key, payload)
        wait_recorded(bus, head, "rec-cli", len(items))
        os.killpg(rec.pid, signal.SIGTERM)
        assert rec.wait(10) == 0, rec.stderr.read()
        handle = bus.subscribe(f"escher/{head}/**", lambda k, p: heard.append((k, p)))
        played = subprocess.run(recorder_command("play", str(out), "--rate", "10"), env=router.env(),
                                capture_output=True, text=True, timeout=30, check=False)
        assert played.returncode == 0, played.stderr
        assert f"played {len(items)} messages" in played.stdout
        deadline = time.monotonic() + 5
        while len(heard) < len(items) and time.monotonic() < deadline:
            time.sleep(0.02)  # the last samples may still be in flight
        handle.undeclare()
    finally:
        bus.close()
        if rec.poll() is None:
            os.killpg(rec.pid, signal.SIGKILL)
            rec.wait()
    assert heard == items
    info = subprocess.run(recorder_command("info", str(out)), capture_output=True, text=True, timeout=30, check=False)
    assert info.returncode == 0 and "status:    complete" in info.stdout


def test_the_real_plant_is_recorded_bit_exact(router, tmp_path: Path):
    head = router.head
    out = tmp_path / "plant.mcap"
    rec = subprocess.Popen(recorder_command("record", "-o", str(out), "--name", "rec-plant", f"escher/{head}/**"),
                           env=router.env(), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                           start_new_session=True)
    bus = router.client()
    heard: dict[tuple[str, int], bytes] = {}

    def on_frame(key: str, payload: bytes) -> None:
        heard[(key, codec.decode_any(payload).frame)] = payload

    try:
        assert wait_for_token(bus, f"escher/{head}/alive/rec-plant")
        handle = bus.subscribe(f"escher/{head}/plant/camera/*", on_frame)
        plant = subprocess.run(escher_command("run", "plant", "--frames", "6", "--stimulus", "fixed_light"),
                               env=router.env(), capture_output=True, text=True, timeout=60, check=False)
        assert plant.returncode == 0, plant.stderr[-2000:]
        wait_recorded(bus, head, "rec-plant", 6 * 5)
        handle.undeclare()
        os.killpg(rec.pid, signal.SIGTERM)
        assert rec.wait(10) == 0
    finally:
        bus.close()
        if rec.poll() is None:
            os.killpg(rec.pid, signal.SIGKILL)
            rec.wait()
    frames = [r for r in read_messages(out, Report(out)) if r.schema == "escher.Frame"]
    assert len(frames) == 12
    for r in frames:
        message = codec.decode_any(r.payload)
        assert (message.width, message.height, message.encoding) == (480, 480, "mono8")
        if (r.key, message.frame) in heard:
            assert heard[(r.key, message.frame)] == r.payload
    assert len(heard) >= 6


class _StopWhenReady(Node):
    """A node that, as soon as the service is ready, receives ``burst`` and is told to stop,
    all before its loop has handled any of it: stopped while behind, deterministically."""

    burst: list[tuple[str, bytes]] = []

    def ready(self) -> None:
        super().ready()
        publisher = self.bus.attach()
        for key, payload in self.burst:
            publisher.put(key, payload)
        self.request_stop()


def test_stopping_with_messages_queued_writes_them_and_finishes_the_file(tmp_path: Path):
    """Ctrl-C, SIGTERM or `escher down` while the recorder is behind: what is queued is
    written and the file gets its footer and index (it used to crash with a TypeError)."""
    items = [(k, codec.encode(m)) for k, m in samples()]
    node = _StopWhenReady("recorder", HEAD, MemoryBus())
    node.burst = items
    path = tmp_path / "behind.mcap"
    try:
        code = service.run(node, service_args("-o", str(path), "--keys", f"escher/{HEAD}/**"))
    finally:
        node.close()
    assert code == 0
    report = Report(path)
    assert [(r.key, r.payload) for r in read_messages(path, report)] == items
    assert report.complete and not report.problems


def test_an_unwritable_output_folder_is_one_line_retried_and_no_crash(router, tmp_path: Path):
    """The output folder goes away mid-run (replaced by a file, so nothing can be made
    there; a read-only folder is the same for a non-root recorder): the recorder logs one
    line, no traceback, counts what it could not write, keeps its token, and once the
    folder is back writes on into a new file; SIGTERM then exits 0."""
    from escher.schemas.messages import Clock

    head, name = router.head, "rec-ro"
    folder = tmp_path / "out"
    proc = subprocess.Popen(
        recorder_command("record", "-o", str(folder / "ro.mcap"), "--max-seconds", "0.5",
                         "--name", name, f"escher/{head}/**"),
        env=router.env(), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
        start_new_session=True)
    bus = router.client()
    sent = [0]

    def put_clock() -> None:
        i = sent[0]
        sent[0] += 1
        bus.put(f"escher/{head}/clock",
                codec.encode(Clock(t=0.1 * i, frame=i, clock="lockstep", period=0.1, wall=0.0)))

    def params() -> dict:
        return query_config(bus, head, name).params

    try:
        assert wait_for_token(bus, f"escher/{head}/alive/{name}")
        for _ in range(5):
            put_clock()
        wait_recorded(bus, head, name, 5)
        folder.rename(tmp_path / "moved")
        folder.write_bytes(b"")
        for _ in range(3):
            put_clock()  # the first of these needs a new file (0.5 s of recorded time)
        poll_until(lambda: params()["unwritten"] >= 3, 20, "the recorder to count unwritten messages")
        assert params()["write_error"]
        folder.unlink()
        (tmp_path / "moved").rename(folder)

        def writes_again() -> bool:
            put_clock()
            return params()["messages"] > 5

        poll_until(writes_again, 20, "the recorder to write again", poll=0.2)
        assert wait_for_token(bus, f"escher/{head}/alive/{name}", timeout=1)
        os.killpg(proc.pid, signal.SIGTERM)
        code = proc.wait(10)
    finally:
        bus.close()
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    err = proc.stderr.read()
    assert code == 0, err[-3000:]
    assert "Traceback" not in err, err[-3000:]
    errors = [line for line in err.splitlines() if "cannot write" in line]
    assert 1 <= len(errors) <= 30 and f"{folder}/ro_001.mcap" in errors[0], err[-3000:]
    assert "writing again" in err
    files = sorted(folder.glob("ro_*.mcap"))
    assert [f.name for f in files][:2] == ["ro_000.mcap", "ro_001.mcap"]
    for path in files:
        report = Report(path)
        list(read_messages(path, report))
        assert report.complete


def _run_in_thread(node: Node, args: argparse.Namespace) -> tuple[threading.Thread, dict[str, int]]:
    result: dict[str, int] = {}
    thread = threading.Thread(target=lambda: result.setdefault("code", service.run(node, args)))
    thread.start()
    return thread, result


def test_a_restarted_recorder_recovers_what_was_published_while_it_was_down(tmp_path: Path):
    """Publishers keep their recent past and the recorder subscribes with history: what
    was published while no recorder ran is in the next file, and what the previous file
    holds is not written again (the real run() twice over the in-memory bus)."""
    from escher.schemas import keys
    from escher.schemas.messages import Clock

    net = MemoryBus()
    plant = Node("plant", HEAD, net.attach())
    clock = plant.publisher(keys.CLOCK, Clock)
    camera = plant.publisher(keys.camera("left"), type(frame("left", 0.0, 0)))
    sent: list[bytes] = []

    def tick() -> None:
        i = len(sent)
        message = Clock(t=0.1 * i, frame=i, clock="lockstep", period=0.1, wall=0.0)
        clock.put(message)
        camera.put(frame("left", 0.1 * i, i))  # camera frames are not kept: lost while down
        sent.append(codec.encode(message))

    out = tmp_path / "r.mcap"
    argv = ["-o", str(out), "--max-seconds", "1000", "--keys", f"escher/{HEAD}/**"]
    first = Node("recorder", HEAD, net.attach())
    thread, result = _run_in_thread(first, service_args(*argv, "--count", "20"))  # 10 clocks, 10 frames
    assert wait_for_token(plant.bus, f"escher/{HEAD}/alive/recorder", timeout=10)
    for _ in range(10):
        tick()
    thread.join(20)
    first.close()
    assert result == {"code": 0}
    for _ in range(10):
        tick()  # nobody records these
    second = Node("recorder", HEAD, net.attach())
    # 10 clocks recovered (the other 10 kept are in r_000 already), then 5 live clocks and frames
    thread, result = _run_in_thread(second, service_args(*argv, "--count", "20"))
    assert wait_for_token(plant.bus, f"escher/{HEAD}/alive/recorder", timeout=10)
    for _ in range(5):
        tick()
    thread.join(20)
    second.close()
    plant.close()
    assert result == {"code": 0}
    life1, life2 = (tmp_path / "r_000.mcap", tmp_path / "r_001.mcap")
    clocks = [[r.payload for r in read_messages(p, Report(p)) if r.schema == "escher.Clock"] for p in (life1, life2)]
    assert clocks[0] == sent[:10]
    assert clocks[1] == sent[10:], "the outage recovered, nothing written twice"
    frames = [codec.decode_any(r.payload).frame for r in read_messages(life2, Report(life2))
              if r.schema == "escher.Frame"]
    assert frames == [20, 21, 22, 23, 24]


def test_a_killed_and_restarted_recorder_loses_nothing_kept_over_zenoh(router, tmp_path: Path):
    """Over Zenoh, with a publisher that keeps its recent past (a Node's, as every service
    has): SIGKILL the recorder once part of what it received is on disk (the rest, its open
    chunk, is lost with it), publish on while it is down, restart it. The two files hold
    every message published, each exactly once."""
    from escher.schemas import keys
    from escher.schemas.messages import Clock

    head, name = router.head, "rec-back"
    out = tmp_path / "back.mcap"

    def start() -> subprocess.Popen:
        return subprocess.Popen(
            recorder_command("record", "-o", str(out), "--max-seconds", "10000", "--flush-interval", "0.2",
                             "--name", name, f"escher/{head}/**"),
            env=router.env(), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
            start_new_session=True)

    plant = Node("plant", head, router.client())
    clock = plant.publisher(keys.CLOCK, Clock)
    sent: list[bytes] = []

    def tick(n: int) -> None:
        for _ in range(n):
            i = len(sent)
            message = Clock(t=0.1 * i, frame=i, clock="lockstep", period=0.1, wall=0.0)
            clock.put(message)
            sent.append(codec.encode(message))

    procs = [start()]
    try:
        assert wait_for_token(plant.bus, f"escher/{head}/alive/{name}")
        tick(20)
        first = tmp_path / "back_000.mcap"
        poll_until(lambda: first.exists() and len(list(read_messages(first, Report(first)))) == 20, 20,
                   "20 messages on disk")
        tick(10)
        wait_recorded(plant.bus, head, name, 30)
        os.killpg(procs[0].pid, signal.SIGKILL)  # before its next flush, say: 10 in its open chunk
        procs[0].wait(10)
        assert wait_for_token(plant.bus, f"escher/{head}/alive/{name}", alive=False)
        tick(30)  # published while no recorder runs
        procs.append(start())
        assert wait_for_token(plant.bus, f"escher/{head}/alive/{name}")
        def handled(n: int):  # recorded, or dropped as already on disk
            params = query_config(plant.bus, head, name).params
            return params["messages"] + params.get("duplicates", 0) >= n and params

        poll_until(lambda: handled(60), 20, "the 60 kept messages")
        tick(10)
        params = poll_until(lambda: handled(70), 20, "the 10 live ones")
        on_disk = len(list(read_messages(first, Report(first))))
        assert params["duplicates"] == on_disk >= 20 and params["messages"] == 70 - on_disk
        os.killpg(procs[1].pid, signal.SIGTERM)
        assert procs[1].wait(10) == 0, procs[1].stderr.read()[-3000:]
    finally:
        plant.close()
        for proc in procs:
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()
    files = sorted(tmp_path.glob("back_*.mcap"))
    assert [f.name for f in files] == ["back_000.mcap", "back_001.mcap"]
    recorded = [r.payload for f in files for r in read_messages(f, Report(f)) if r.schema == "escher.Clock"]
    assert sorted(recorded, key=lambda p: codec.decode_any(p).frame) == sent


def test_a_recorder_that_falls_behind_drops_and_counts_instead_of_growing(tmp_path: Path, monkeypatch):
    """What waits for the recorder's loop is bounded (MAX_QUEUED_BYTES): on top of it,
    messages are dropped and counted as ``behind``, so memory cannot grow without bound
    (a recorder stuck behind once grew past 1.39 GB)."""
    items = [(k, codec.encode(m)) for k, m in samples()]
    limit = sum(len(p) for _, p in items[:4])
    monkeypatch.setattr(service, "MAX_QUEUED_BYTES", limit)
    node = _StopWhenReady("recorder", HEAD, MemoryBus())
    node.burst = items  # all arrive before the loop handles any
    path = tmp_path / "behind.mcap"
    try:
        assert service.run(node, service_args("-o", str(path), "--keys", f"escher/{HEAD}/**")) == 0
    finally:
        node.close()
    report = Report(path)
    written = [(r.key, r.payload) for r in read_messages(path, report)]
    assert written == items[:len(written)] and 4 <= len(written) < len(items)
    assert report.complete
