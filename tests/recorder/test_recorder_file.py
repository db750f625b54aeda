"""Recording to MCAP: every message type round-trips, images survive bit-exact, files
read back with the official reader, schemas are the models' own, rotation, versions."""

from __future__ import annotations

import base64
import json
from pathlib import Path

import pytest
from mcap.reader import make_reader
from recorder_samples import HEAD, frame, record, samples

from escher.errors import ConfigError
from escher.schemas import codec
from escher.schemas.export import json_schema
from escher.schemas.messages import BY_SCHEMA, Clock, JointCommand
from escher.services.recorder.core import Recorder, RecorderSettings
from escher.services.recorder.mcapio import RAW_IMAGE, RAW_IMAGE_SCHEMA
from escher.services.recorder.read import Report, read_messages

EPOCH = 1_000_000_000_000


def test_every_message_type_round_trips(tmp_path: Path):
    items = samples()
    path = tmp_path / "all.mcap"
    recorder = record(path, items)
    assert recorder.messages == len(items) and not recorder.dropped
    report = Report(path)
    got = list(read_messages(path, report))
    assert report.complete and not report.problems and report.stopped is None
    assert [(r.key, r.payload) for r in got] == [(k, codec.encode(m)) for k, m in items]
    for (_key, message), rec in zip(items, got, strict=True):
        assert codec.decode_any(rec.payload) == message
        assert rec.schema == message.SCHEMA


def test_log_time_is_the_stamp_and_stampless_messages_take_the_latest(tmp_path: Path):
    path = tmp_path / "t.mcap"

    def clock(t: float, k: int) -> Clock:
        return Clock(t=t, frame=k, clock="lockstep", period=0.1, wall=5.0)

    items = [(f"escher/{HEAD}/clock", clock(0.0, 0)), (f"escher/{HEAD}/clock", clock(0.1, 1)),
             (f"escher/{HEAD}/x/config", samples()[-1][1]), (f"escher/{HEAD}/clock", clock(0.2, 2))]
    record(path, items)
    with path.open("rb") as f:
        times = [(m.log_time, m.publish_time) for _, _, m in make_reader(f).iter_messages(log_time_order=False)]
    ns = [EPOCH, EPOCH + 100_000_000, EPOCH + 100_000_000, EPOCH + 200_000_000]
    assert times == [(t, t) for t in ns]


def test_images_survive_bit_exact_and_show_as_foxglove_raw_images(tmp_path: Path):
    frames = [frame(eye, 0.1 * i, i, seed=7) for i in range(5) for eye in ("left", "right")]
    items = [(f"escher/{HEAD}/plant/camera/{f.eye}", f) for f in frames]
    path = tmp_path / "img.mcap"
    record(path, items)
    got = list(read_messages(path, Report(path)))
    assert [r.payload for r in got] == [codec.encode(f) for f in frames]
    with path.open("rb") as f:
        reader = make_reader(f)
        images = [(s, c, m) for s, c, m in reader.iter_messages(log_time_order=False) if s.name == RAW_IMAGE]
    assert len(images) == len(frames)
    schema, channel, msg = images[0]
    assert json.loads(schema.data) == RAW_IMAGE_SCHEMA and schema.encoding == "jsonschema"
    assert channel.topic == f"escher/{HEAD}/plant/camera/left" and channel.message_encoding == "json"
    body = json.loads(msg.data)
    assert set(body) == {"timestamp", "frame_id", "width", "height", "encoding", "step", "data"}
    assert (body["width"], body["height"], body["step"], body["encoding"]) == (64, 48, 64, "mono8")
    assert base64.b64decode(body["data"]) == frames[0].data
    assert body["timestamp"] == {"sec": EPOCH // 10**9, "nsec": 0}


def test_the_official_reader_reads_summary_schemas_and_channels(tmp_path: Path):
    items = samples()
    path = tmp_path / "all.mcap"
    record(path, items)
    with path.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics.chunk_count >= 1
        schemas = {s.name: s for s in summary.schemas.values()}
        messages = list(reader.iter_messages())
    # one schema per type (the Frame's header schema plus Foxglove's RawImage)
    assert sorted(schemas) == sorted({*BY_SCHEMA, RAW_IMAGE})
    for name, cls in BY_SCHEMA.items():
        assert schemas[name].encoding == "jsonschema"
        assert json.loads(schemas[name].data) == json_schema(cls)  # the pydantic model's own
    assert len(messages) == len(items) + 1  # the frame is an image plus a header
    for _schema, channel, msg in messages:
        assert channel.message_encoding == "json"
        json.loads(msg.data)
    topics = {c.topic for c in summary.channels.values()}
    assert f"escher/{HEAD}/plant/camera/left/header" in topics


def test_a_schema_is_registered_once_per_file(tmp_path: Path):
    items = [(f"escher/{HEAD}/joint/{j}/command", JointCommand(t=0.0, frame=0, joint=j, kind="hold"))
             for j in ("pan", "tilt", "vergence_left", "vergence_right")] * 3
    path = tmp_path / "c.mcap"
    record(path, items)
    with path.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert [s.name for s in summary.schemas.values()] == ["escher.JointCommand"]
    assert len(summary.channels) == 4


def test_invalid_payloads_are_dropped_and_counted(tmp_path: Path):
    key = f"escher/{HEAD}/junk"
    items = [(key, b"not json"), (key, b'{"schema": "escher.Nope", "version": 1}'), *samples()[:2]]
    path = tmp_path / "d.mcap"
    recorder = record(path, items)
    assert recorder.dropped == {key: 2} and recorder.messages == 2
    report = Report(path)
    assert len(list(read_messages(path, report))) == 2
    assert json.loads(report.metadata["escher.recorder.close"]["dropped"]) == {key: 2}


def test_rotation_by_size_closes_complete_files(tmp_path: Path):
    frames = [frame("left", 0.1 * i, i) for i in range(30)]
    items = [(f"escher/{HEAD}/plant/camera/left", f) for f in frames]
    recorder = record(tmp_path / "rot.mcap", items, max_bytes=8_000, chunk_size=2_000)
    files = recorder.closed_files
    assert len(files) >= 3
    assert [p.name for p in files] == [f"rot_{i:03d}.mcap" for i in range(len(files))]
    replayed = []
    for path in files:
        with path.open("rb") as f:
            assert make_reader(f).get_summary() is not None  # index and summary: complete
        report = Report(path)
        replayed += [r.payload for r in read_messages(path, report)]
        assert report.complete
        assert report.metadata["escher.recording"]["epoch_ns"] == str(EPOCH)
    assert replayed == [codec.encode(f) for f in frames]


def test_rotation_by_recorded_duration(tmp_path: Path):
    clock = [(f"escher/{HEAD}/clock", Clock(t=0.1 * i, frame=i, clock="lockstep", period=0.1, wall=0.0))
             for i in range(25)]
    recorder = record(tmp_path / "dur.mcap", clock, max_seconds=1.0)
    counts = [len(list(read_messages(p, Report(p)))) for p in recorder.closed_files]
    assert counts == [10, 10, 5]


def test_a_clock_that_goes_back_starts_a_new_file(tmp_path: Path):
    run = [(f"escher/{HEAD}/clock", Clock(t=0.5 * i, frame=i, clock="lockstep", period=0.5, wall=0.0))
           for i in range(5)]
    recorder = record(tmp_path / "reset.mcap", run + run, max_bytes=10**9)
    assert len(recorder.closed_files) == 2


def test_an_existing_file_is_never_overwritten(tmp_path: Path):
    path = tmp_path / "x.mcap"
    path.write_bytes(b"precious")
    with pytest.raises(ConfigError, match="exists"):
        record(path, samples()[:1])
    assert path.read_bytes() == b"precious"


def test_an_old_version_payload_still_decodes(tmp_path: Path):
    """A version-1 payload lacking fields added later (with defaults) reads with today's code,
    by the schema name it carries itself; the file says which version each schema was."""
    old = {"schema": "escher.JointCommand", "version": 1, "t": 0.2, "frame": 6,
           "joint": "tilt", "kind": "velocity", "value": 0.3}  # no u_fb/u_nn/mode: "added later"
    key = f"escher/{HEAD}/joint/tilt/command"
    path = tmp_path / "old.mcap"
    record(path, [(key, json.dumps(old).encode())])
    report = Report(path)
    (rec,) = read_messages(path, report)
    message = codec.decode_any(rec.payload)
    assert isinstance(message, JointCommand) and message.version == 1
    assert (message.u_fb, message.mode) == (0.0, "linear")  # the defaults of the new fields
    assert rec.schema == codec.schema_of(rec.payload) == "escher.JointCommand"
    (schema,) = report.schemas.values()
    assert json.loads(schema.data)["$id"] == f"escher.JointCommand/v{JointCommand.VERSION}"
    assert json.loads(report.metadata["escher.recording"]["schemas"])["escher.JointCommand"] == JointCommand.VERSION


def test_a_newer_version_than_the_reader_is_refused_with_a_reason(tmp_path: Path):
    newer = {"schema": "escher.Clock", "version": Clock.VERSION + 1, "t": 0.0, "frame": 0,
             "clock": "lockstep", "period": 0.1, "wall": 0.0}
    recorder = record(tmp_path / "new.mcap", [(f"escher/{HEAD}/clock", json.dumps(newer).encode())])
    assert recorder.dropped and "newer than this reader" in recorder.last_drop


def test_a_restarted_rotating_recorder_continues_after_the_files_there(tmp_path: Path):
    """A recorder killed and restarted by its launcher must not stop at its own old file."""
    first = record(tmp_path / "r.mcap", samples()[:3], max_bytes=10**9)
    (tmp_path / "r_007.mcap").write_bytes(b"precious")  # left by an earlier life, say
    second = record(tmp_path / "r.mcap", samples()[:3], max_bytes=10**9)
    assert first.closed_files == [tmp_path / "r_000.mcap"]
    assert second.closed_files == [tmp_path / "r_008.mcap"]
    assert (tmp_path / "r_007.mcap").read_bytes() == b"precious"
    assert len(list(read_messages(second.closed_files[0], Report(second.closed_files[0])))) == 3


def test_only_the_plants_clock_key_starts_a_new_file(tmp_path: Path):
    """A Clock (or JointState, GroundTruth) whose stamp goes back on any other key is a
    message like any other: 50 of them used to make 51 files. The plant's clock key,
    ``escher/<head>/clock``, going back still starts a new run's file."""
    def clock(t: float, i: int) -> Clock:
        return Clock(t=t, frame=i, clock="lockstep", period=0.1, wall=0.0)

    p = f"escher/{HEAD}/"
    forged = [(p + ("plant/truth" if i % 3 else "vision/left/target"), clock(1000.0 - 10.0 * i, i))
              for i in range(50)]
    joints = samples()[1]
    assert joints[0] == p + "plant/joints"
    back = [(p + "plant/joints", joints[1].model_copy(update={"t": t})) for t in (900.0, 5.0, 800.0)]
    recorder = record(tmp_path / "forged.mcap", [(p + "clock", clock(1000.0, 0)), *forged, *back],
                      max_bytes=10**9)
    assert len(recorder.closed_files) == 1 and recorder.messages == 54
    run = [(p + "clock", clock(0.5 * i, i)) for i in range(5)]
    restarted = record(tmp_path / "restart.mcap", run + forged[:3] + run, max_bytes=10**9)
    assert len(restarted.closed_files) == 2


def test_a_recording_is_capped_on_disk_by_default(tmp_path: Path):
    """Without any flag a file is closed at its size cap and the next one opened (the
    output keeps its exact name, as without rotation), and a recording's files together
    stay within their cap, the oldest deleted to make room: nothing grows without bound."""
    from escher.services.recorder.core import DEFAULT_FILE_BYTES, DEFAULT_TOTAL_BYTES

    defaults = RecorderSettings(output=tmp_path / "d.mcap")
    assert (defaults.file_bytes, defaults.max_total_bytes) == (DEFAULT_FILE_BYTES, DEFAULT_TOTAL_BYTES)
    assert DEFAULT_FILE_BYTES <= DEFAULT_TOTAL_BYTES <= 8 * 2**30
    frames = [(f"escher/{HEAD}/plant/camera/left", frame("left", 0.1 * i, i)) for i in range(60)]
    cap = 30_000
    recorder = record(tmp_path / "cap.mcap", frames, file_bytes=8_000, chunk_size=2_000, max_total_bytes=cap)
    closed = recorder.closed_files
    assert len(closed) > 6 and [p.name for p in closed[:2]] == ["cap.mcap", "cap_001.mcap"]
    on_disk = sorted(tmp_path.glob("cap*.mcap"))
    assert on_disk == sorted(recorder.files) == sorted(p for p in closed if p not in recorder.deleted_files)
    assert recorder.deleted_files == closed[:len(recorder.deleted_files)] and len(on_disk) >= 2
    # each file may pass its size by up to one message (about 3.2 kB here) and its summary
    assert sum(p.stat().st_size for p in on_disk) <= cap + 6_000
    kept = [r.payload for p in recorder.files for r in read_messages(p, Report(p))]
    assert kept == [codec.encode(f) for _, f in frames][-len(kept):], "the newest, in order"
    with pytest.raises(ConfigError, match="at least the size of one file"):
        RecorderSettings(output=tmp_path / "e.mcap", max_bytes=10**6, max_total_bytes=10**5)


def test_a_write_error_abandons_the_file_and_retries_with_a_new_one(tmp_path: Path, monkeypatch):
    """The output folder replaced mid-run (so no new file can be made there), then a full
    disk on the open file: each error abandons the file, counts what could not be written,
    raises nothing, and a retry after RETRY_S writes to a new file once writing works."""
    from escher.services.recorder import mcapio
    from escher.services.recorder.core import RETRY_S

    folder = tmp_path / "out"
    clock = [(f"escher/{HEAD}/clock", Clock(t=0.1 * i, frame=i, clock="lockstep", period=0.1, wall=0.0))
             for i in range(40)]
    payloads = [(k, codec.encode(m)) for k, m in clock]
    recorder = Recorder(RecorderSettings(output=folder / "w.mcap", max_seconds=0.5, epoch_ns=10**12))
    wall = [10**12]

    def add(i: int, step_s: float = 0.001) -> bool:
        wall[0] += int(step_s * 1e9)
        return recorder.add(*payloads[i], wall_ns=wall[0])

    assert all(add(i) for i in range(5))  # w_000.mcap holds 0..4
    folder.rename(tmp_path / "moved")
    folder.write_bytes(b"")  # the folder is now a file: w_001.mcap cannot be made
    assert not add(5) and recorder.failing and "w_001.mcap" in recorder.last_write_error
    assert not add(6) and recorder.write_errors == 1, "no new attempt before RETRY_S"
    assert not add(7, RETRY_S) and recorder.write_errors == 2, "retried, failed again"
    folder.unlink()
    (tmp_path / "moved").rename(folder)
    assert add(8, RETRY_S) and not recorder.failing  # retried: works again
    assert all(add(i) for i in range(9, 12))
    real_write = mcapio._DirectFile.write

    def full(self, data):  # the disk is full
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(mcapio._DirectFile, "write", full)
    recorder.flush(wall[0])
    assert recorder.failing and "No space left" in recorder.last_write_error
    monkeypatch.setattr(mcapio._DirectFile, "write", real_write)
    assert not add(12)  # within RETRY_S of the error: counted, not written
    assert all(add(i, RETRY_S) for i in range(13, 40))
    files = recorder.close()
    assert recorder.unwritten == {payloads[0][0]: 4}
    assert recorder.messages == 40 - 4
    written = [(p, Report(p)) for p in files]
    read = {r.payload for p, report in written for r in read_messages(p, report)}
    lost_in_full_file = {payloads[i][1] for i in range(8, 12)} - read  # its open chunk never reached disk
    assert read | lost_in_full_file | {payloads[i][1] for i in (5, 6, 7, 12)} == {p for _, p in payloads}
    assert [report.complete for _, report in written].count(False) == 1  # only the abandoned one
