"""Damaged files: truncated and corrupt recordings read up to what is readable and say
where and why they stopped; info and export on good and bad input."""

from __future__ import annotations

import csv
import io
from pathlib import Path

import pytest
from recorder_samples import HEAD, frame, record, samples

from escher.schemas import codec
from escher.schemas.messages import JointState
from escher.services.recorder.info import export_csv, format_info, info
from escher.services.recorder.read import NotMcap, Report, read_messages


def frames_file(path: Path, n: int = 40) -> list[bytes]:
    frames = [frame("left", 0.05 * i, i) for i in range(n)]
    record(path, [(f"escher/{HEAD}/plant/camera/left", f) for f in frames], chunk_size=4_000)
    return [codec.encode(f) for f in frames]


def test_a_truncated_file_replays_its_full_chunks_and_says_where_it_stopped(tmp_path: Path):
    path = tmp_path / "t.mcap"
    payloads = frames_file(path)
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    report = Report(cut)
    got = [r.payload for r in read_messages(cut, report)]
    assert 5 < len(got) < len(payloads)
    assert got == payloads[: len(got)]  # a prefix, each bit-exact
    assert not report.complete
    assert report.stopped.startswith("stopped at byte ")
    assert "truncated" in report.stopped or "without a footer" in report.stopped


def test_a_corrupt_chunk_is_skipped_and_reading_goes_on(tmp_path: Path):
    path = tmp_path / "c.mcap"
    payloads = frames_file(path)
    data = bytearray(path.read_bytes())
    middle = len(data) // 2
    data[middle : middle + 16] = b"\xff" * 16  # inside some chunk's compressed data
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    report = Report(bad)
    got = [r.payload for r in read_messages(bad, report)]
    assert report.problems, "the damage must be reported"
    assert any("corrupt" in p and "skipped" in p for p in report.problems)
    assert set(got) <= set(payloads) and 0 < len(got) < len(payloads)
    assert got[-1] == payloads[-1] or report.stopped  # reading went on past the damage


def test_garbage_after_the_header_stops_with_a_reason(tmp_path: Path):
    path = tmp_path / "g.mcap"
    frames_file(path)
    data = path.read_bytes()
    bad = tmp_path / "garbage.mcap"
    bad.write_bytes(data[:200] + b"\x06" + b"\xff" * 8 + b"junk")
    report = Report(bad)
    list(read_messages(bad, report))
    assert "runs past the end of the file" in report.stopped


@pytest.mark.parametrize("content", [b"", b"hello world", b"\x89MCAP"])
def test_info_of_a_non_mcap_file_is_one_line(tmp_path: Path, content: bytes):
    path = tmp_path / "x.mcap"
    path.write_bytes(content)
    with pytest.raises(NotMcap) as err:
        info(path)
    assert "\n" not in str(err.value) and "not an MCAP file" in str(err.value)
    with pytest.raises(NotMcap, match="no such file"):
        info(tmp_path / "missing.mcap")


def test_info_lists_duration_counts_rates_and_schemas(tmp_path: Path):
    path = tmp_path / "i.mcap"
    items = [(k, m.model_copy(update={"t": 0.1 * i, "frame": i}) if hasattr(m, "t") else m)
             for i in range(11) for k, m in samples()[:3]]
    record(path, items)
    result = info(path)
    assert result.messages == 33 and result.duration == pytest.approx(1.0)
    assert result.keys[f"escher/{HEAD}/plant/joints"].rate == pytest.approx(10.0)
    assert result.keys[f"escher/{HEAD}/plant/camera/left"].count == 11
    text = format_info(result)
    assert "complete" in text and "escher.JointState (v1, jsonschema)" in text
    assert "foxglove.RawImage" in text


def test_export_writes_flattened_fields_as_csv(tmp_path: Path):
    path = tmp_path / "e.mcap"
    key = f"escher/{HEAD}/plant/joints"
    base = samples()[1][1]
    states = [base.model_copy(update={"t": 0.1 * i, "frame": i}) for i in range(4)]
    record(path, [(key, s) for s in states] + samples()[2:3])
    out = io.StringIO()
    assert export_csv(path, key, out) == 4
    rows = list(csv.DictReader(io.StringIO(out.getvalue())))
    assert rows[0]["schema"] == "escher.JointState" and rows[0]["key"] == key
    assert [int(r["frame"]) for r in rows] == [0, 1, 2, 3]
    assert float(rows[2]["joints.pan.q"]) == 0.1 and rows[2]["joints.pan.held"] == "false"
    rebuilt = JointState.model_validate({"t": float(rows[3]["t"]), "frame": 3, "joints": {
        j: {"q": float(rows[3][f"joints.{j}.q"]), "qdot": float(rows[3][f"joints.{j}.qdot"])}
        for j in base.joints}})
    assert rebuilt == states[3]
    frames = io.StringIO()
    export_csv(path, f"escher/{HEAD}/plant/camera/*", frames)
    header = frames.getvalue().splitlines()[0].split(",")
    assert "width" in header and "data" not in header
