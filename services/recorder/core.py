"""The recorder's pure core: payloads in, MCAP files out (no Zenoh here).

Decisions (see also :mod:`escher.services.recorder.mcapio` for the layout):

* **Time.** A message's ``log_time`` and ``publish_time`` are ``epoch_ns + t``, with
  ``t`` its own stamp (simulated time in a lockstep run, capture time on a real head),
  not the time it happened to arrive: a lockstep run at 16x real time replays and
  scores as the 30 Hz run it simulates, and a message's place in the file does not
  depend on network jitter. ``epoch_ns`` is fixed per recording: the wall clock at the
  first message minus that message's ``t`` (so times look like dates in Foxglove), or
  a value given with ``--epoch`` (deterministic files). A message without ``t``
  (a ``ConfigReply``, say) is stamped with the latest ``t`` seen, so the file stays in
  simulated time. Wall time is not lost: every ``Clock`` carries ``wall``.
* **A clock that jumps back** by more than :data:`RESET_S` (the plant restarted)
  starts a new file with a new epoch, so no file's clock goes backwards. Only a
  ``Clock`` on a plant's clock key (``escher/<head>/clock``, compared with that key's
  own latest stamp) can do that: any other message, whatever its schema, keeps its
  stamp in the open file, so answers that reach the recorder late (buffered across a
  network outage) stay where they are, and a Clock-schema message put on some other
  key cannot split the recording (50 such messages used to make 51 files).
* **Unknown or invalid payloads are dropped and counted per key**, as every escher
  subscriber drops them: a channel needs a schema to be read, and replaying a payload
  no service accepted reproduces nothing. The counts go into the file's close metadata
  and the recorder's config reply.
* **Losses upstream are counted.** Zenoh drops samples under congestion before they
  reach the recorder (nothing in lockstep waits for it); a ``frame`` index that jumps
  by more than one on a key of a per-frame stream counts the frames missing there
  (``gaps``), logged and
  written to the close metadata, so an incomplete recording says so.
* **Images may be decimated** (``image_every = N`` keeps frame indices divisible by N
  on Frame keys): raw 480x480 images are about 100 KB each after compression, and a
  short sample must stay small. Everything else is always kept in full.
* **Rotation** by size (bytes on disk, checked after each message, so a file may
  exceed the limit by up to one chunk) or by recorded duration (simulated seconds).
  With rotation on, files are ``<stem>_000.mcap``, ``<stem>_001.mcap`` …; without, the
  output is exactly the name given. An existing file is never overwritten.
* **A recording is capped on disk by default** (a lockstep run with images writes about
  2 GB in 5 minutes): a file is closed at :data:`DEFAULT_FILE_BYTES` even without
  rotation (the next one is ``<stem>_001.mcap``), as rosbag2's ``--max-bag-size`` splits,
  and a recording's files together stay within :data:`DEFAULT_TOTAL_BYTES`: to open a new
  file, room for a whole one is made by deleting the oldest (an earlier life's first),
  as rosbag2's circular logging does. Files exceed their size by up to a chunk.
* **A write error is not a crash.** An ``OSError`` while opening, writing or closing a
  file (the folder made read-only, a full disk) abandons that file as a crash would
  (readable up to its last closed chunk), counts the messages it could not write
  (``unwritten``) and tries again with a new file :data:`RETRY_S` later.
* **A restarted recorder recovers the recent past.** Publishers keep their last
  :data:`escher.schemas.keys.HISTORY` samples per key (not camera frames) and the recorder
  subscribes with history, so what was published while it was down (and what its
  killed file's open chunk lost) comes to it first. What its previous file already
  holds is dropped (counted as ``duplicates``): :meth:`Recorder.load_prior` reads the
  payloads of the last file of the sequence, at most ``keys.HISTORY`` per key, and a payload
  received on the same key within :data:`PRIOR_S` of the first message is dropped once.
  Payloads carry their own stamps, so two different messages never look alike.
* **A restarted recorder continues.** With rotation on, numbering starts after the
  highest ``<stem>_NNN.mcap`` already there, so a recorder that was killed and restarted
  by its launcher leaves the killed file as it was (readable up to its last closed
  chunk) and goes on in the next one. Without rotation an existing output is refused at
  start: give a recorder that may restart ``--max-bytes`` or ``--max-seconds``.
"""

from __future__ import annotations

import hashlib
import json
import re
import time
from collections import Counter, deque
from dataclasses import dataclass, field
from pathlib import Path

from mcap.records import Message

from escher.errors import ConfigError, DecodeError
from escher.schemas import keys
from escher.schemas.codec import MAGIC, decode_any
from escher.schemas.messages import (
    BY_SCHEMA,
    Clock,
    FelDiagnostics,
    Frame,
    GroundTruth,
    JointCommand,
    JointState,
    TargetObservation,
)

from .mcapio import FORMAT, ROLE_MESSAGE, McapFile, entries_for, to_ns
from .read import Report, iter_records

PER_FRAME = (Clock, JointState, GroundTruth, Frame, TargetObservation, JointCommand, FelDiagnostics)

RESET_S = 1.0
DEFAULT_CHUNK = 1024 * 1024
DEFAULT_FILE_BYTES = 512 * 1024 * 1024
DEFAULT_TOTAL_BYTES = 4 * 1024**3
RETRY_S = 1.0
PRIOR_S = 10.0  # history comes first: compare with the previous file only this long
PRIOR_SMALL = 16 * 1024 * 1024  # a last file smaller than this: read the one before too


def _digest(key: str, payload: bytes) -> bytes:
    return hashlib.blake2b(key.encode() + b"\0" + payload, digest_size=16).digest()


def recent_payloads(path: Path, per_key: int = keys.HISTORY) -> set[bytes]:
    """Digests of the last ``per_key`` messages of every non-image key of a file, as far as
    it reads (a killed recorder's file up to its last chunk)."""
    report = Report(path)
    last: dict[int, deque[bytes]] = {}
    for record in iter_records(path, report):
        if not isinstance(record, Message):
            continue
        channel = report.channels.get(record.channel_id)
        if channel is None or channel.metadata.get("escher_role", ROLE_MESSAGE) != ROLE_MESSAGE:
            continue
        key = channel.metadata.get("escher_key", channel.topic)
        last.setdefault(record.channel_id, deque(maxlen=per_key)).append(_digest(key, bytes(record.data)))
    return {d for kept in last.values() for d in kept}


def is_clock_key(key: str) -> bool:
    """Whether ``key`` is a plant's clock key, ``escher/<head>/clock``."""
    parts = key.split("/")
    return len(parts) == 3 and parts[0] == keys.ROOT and parts[2] == keys.CLOCK


@dataclass(frozen=True)
class RecorderSettings:
    """Where and how to write; validated once at the boundary."""

    output: Path
    keys: tuple[str, ...] = ("escher/**",)
    max_bytes: int | None = None
    max_seconds: float | None = None
    chunk_size: int = DEFAULT_CHUNK
    epoch_ns: int | None = None
    image_every: int = 1
    # The cap on disk, whether or not the recording rotates (see the module docstring).
    file_bytes: int = DEFAULT_FILE_BYTES
    max_total_bytes: int = DEFAULT_TOTAL_BYTES

    def __post_init__(self) -> None:
        if self.image_every < 1:
            raise ConfigError(f"image_every must be at least 1, got {self.image_every}")
        if self.max_bytes is not None and self.max_bytes <= 0:
            raise ConfigError(f"max_bytes must be positive, got {self.max_bytes}")
        if self.max_seconds is not None and not self.max_seconds > 0:
            raise ConfigError(f"max_seconds must be positive, got {self.max_seconds}")
        if self.chunk_size <= 0:
            raise ConfigError(f"chunk_size must be positive, got {self.chunk_size}")
        if self.file_bytes <= 0:
            raise ConfigError(f"file_bytes must be positive, got {self.file_bytes}")
        if self.max_total_bytes < self.split_bytes:
            raise ConfigError(f"the cap on a recording ({self.max_total_bytes} bytes) must be at "
                              f"least the size of one file ({self.split_bytes} bytes)")
        if self.output.suffix != ".mcap":
            raise ConfigError(f"output {self.output} must end in .mcap")

    @property
    def rotating(self) -> bool:
        return self.max_bytes is not None or self.max_seconds is not None

    @property
    def split_bytes(self) -> int:
        """A file is closed once it has this many bytes on disk."""
        return self.max_bytes if self.max_bytes is not None else self.file_bytes

    def sequence(self) -> list[Path]:
        """The numbered files of this recording already on disk (an earlier life's), oldest
        first."""
        out = self.output
        if not out.parent.is_dir():
            return []
        pattern = re.compile(re.escape(out.stem) + r"_(\d{3,})" + re.escape(out.suffix) + "$")
        found = [(int(m.group(1)), p) for p in out.parent.iterdir() if (m := pattern.match(p.name))]
        return [p for _, p in sorted(found)]

    def path(self, index: int) -> Path:
        """The name of the ``index``-th file of this recording. Without rotation the first
        is the output itself; a later one (the plant's clock went back: a new run) is
        ``<stem>_001.mcap``, … as with rotation, since a file is never overwritten."""
        if not self.rotating and index == 0:
            return self.output
        return self.output.with_name(f"{self.output.stem}_{index:03d}{self.output.suffix}")


@dataclass
class Recorder:
    """Writes every valid escher payload it is given; rotates; closes cleanly."""

    settings: RecorderSettings
    dropped: Counter[str] = field(default_factory=Counter)
    recorded: Counter[str] = field(default_factory=Counter)
    gaps: Counter[str] = field(default_factory=Counter)
    skipped: Counter[str] = field(default_factory=Counter)  # images left out by image_every
    unwritten: Counter[str] = field(default_factory=Counter)  # lost to write errors
    closed_files: list[Path] = field(default_factory=list)
    deleted_files: list[Path] = field(default_factory=list)  # the oldest, over max_total_bytes
    duplicates: Counter[str] = field(default_factory=Counter)  # already in the previous file
    write_errors: int = 0
    last_drop: str = ""
    last_gap: str = ""
    last_write_error: str = ""
    _file: McapFile | None = None
    _index: int = 0
    _epoch_ns: int | None = None
    _latest_t_ns: int = 0
    _clock_max_ns: dict[str, int] = field(default_factory=dict)  # per plant clock key
    _last_frame: dict[str, int] = field(default_factory=dict)
    _earlier: list[Path] = field(default_factory=list)  # an earlier life's files (rotating)
    _retry_ns: int | None = None  # after a write error: no new file before this wall time
    _prior: set[bytes] = field(default_factory=set)  # digests of the previous file's last messages
    _prior_until_ns: int | None = None

    def __post_init__(self) -> None:
        if not self.settings.rotating and self.settings.output.exists():
            raise ConfigError(f"{self.settings.output} exists; give another name (never overwritten), "
                              "or rotate (--max-bytes/--max-seconds): a rotating recorder continues "
                              "after the files already there")
        if self.settings.rotating:
            self._earlier = self.settings.sequence()
        self._index = self._next_free_index()

    def _next_free_index(self) -> int:
        """With rotation: one past the highest ``<stem>_NNN.mcap`` already there (a restart)."""
        if not self.settings.rotating:
            return 0
        taken = self.settings.sequence()
        return int(taken[-1].stem.rsplit("_", 1)[1]) + 1 if taken else 0

    def load_prior(self) -> list[Path]:
        """Read what an earlier life's last file holds, so that history received again is
        not written twice; the files read."""
        read = self._earlier[-1:]
        if read and read[0].stat().st_size < PRIOR_SMALL:
            read = self._earlier[-2:]
        for path in read:
            self._prior |= recent_payloads(path)
        return read

    def _seen_before(self, key: str, payload: bytes, wall_ns: int) -> bool:
        if not self._prior or payload[:4] == MAGIC:  # camera frames are never kept as history
            return False
        if self._prior_until_ns is None:
            self._prior_until_ns = wall_ns + to_ns(PRIOR_S)
        if wall_ns > self._prior_until_ns:
            self._prior.clear()
            return False
        digest = _digest(key, payload)
        if digest not in self._prior:
            return False
        self._prior.discard(digest)
        self.duplicates[key] += 1
        return True

    @property
    def messages(self) -> int:
        return sum(self.recorded.values())

    @property
    def current(self) -> Path | None:
        return self._file.path if self._file is not None else None

    @property
    def next_path(self) -> Path:
        """The file being written, or the one the next message opens."""
        return self.current or self.settings.path(self._index)

    @property
    def files(self) -> list[Path]:
        """Every file this recorder wrote and did not delete, the open one last."""
        kept = [p for p in self.closed_files if p not in self.deleted_files]
        return kept + ([self._file.path] if self._file is not None else [])

    def add(self, key: str, payload: bytes, wall_ns: int | None = None) -> bool:
        """Record one payload received on ``key``; False (and counted) if it was dropped."""
        wall_ns = time.time_ns() if wall_ns is None else wall_ns
        if self._seen_before(key, payload, wall_ns):
            return True  # history this recording holds already
        try:
            message = decode_any(payload)
        except DecodeError as exc:
            self.dropped[key] += 1
            self.last_drop = f"{key}: {exc}"
            return False
        index = getattr(message, "frame", None)
        if isinstance(index, int):
            last = self._last_frame.get(key)
            # Only streams published once per frame can have gaps (not categories, prototypes).
            if last is not None and index > last + 1 and isinstance(message, PER_FRAME):
                self.gaps[key] += index - last - 1
                self.last_gap = f"{key}: frames {last + 1}..{index - 1} never arrived"
            self._last_frame[key] = index
            if isinstance(message, Frame) and index % self.settings.image_every:
                self.skipped[key] += 1
                return True
        t = getattr(message, "t", None)
        t_ns = to_ns(t) if isinstance(t, float) else None
        # Only a plant's own clock going back means a new run: other messages may arrive
        # late (answers buffered across a network outage) and keep their own stamps.
        clock_key = t_ns is not None and isinstance(message, Clock) and is_clock_key(key)
        if clock_key and t_ns is not None and key in self._clock_max_ns \
                and t_ns + to_ns(RESET_S) < self._clock_max_ns[key]:
            self._close_file()  # the clock went back: a new run, a new file and epoch
            self._epoch_ns = None
            self._clock_max_ns.clear()
        if self._epoch_ns is None:
            self._epoch_ns = self.settings.epoch_ns if self.settings.epoch_ns is not None \
                else wall_ns - (t_ns or 0)
        log_ns = self._epoch_ns + (t_ns if t_ns is not None else self._latest_t_ns)
        if not 0 <= log_ns < 2**64:  # MCAP times are unsigned 64-bit ns
            self.dropped[key] += 1
            self.last_drop = f"{key}: t = {t} s puts it outside this recording's time range"
            return False
        if t_ns is not None:
            self._latest_t_ns = t_ns
        if clock_key and t_ns is not None:
            self._clock_max_ns[key] = max(self._clock_max_ns.get(key, t_ns), t_ns)
        if self._retry_ns is not None and wall_ns < self._retry_ns:
            self.unwritten[key] += 1  # the last attempt failed: not again before retry_ns
            return False
        try:
            self._rotate_for_duration(log_ns)
            out = self._open()
            out.write(entries_for(key, message, payload, log_ns), log_ns)
        except OSError as exc:
            self.unwritten[key] += 1
            self._write_failed(exc, wall_ns)
            return False
        self.recorded[key] += 1
        self._retry_ns = None
        if out.bytes_written >= self.settings.split_bytes:
            try:
                self._close_file()
            except OSError as exc:
                self._write_failed(exc, wall_ns, self.closed_files[-1])
        return True

    def _write_failed(self, exc: OSError, wall_ns: int, path: Path | None = None) -> None:
        """Abandon the open file (as a crash would leave it) and retry later with a new one."""
        path = path or (self._file.path if self._file is not None else self.settings.path(self._index))
        if self._file is not None:
            out, self._file = self._file, None
            out.abandon()
            self.closed_files.append(out.path)
        self.write_errors += 1
        self.last_write_error = f"{path}: {exc.strerror or exc}"
        self._retry_ns = wall_ns + to_ns(RETRY_S)

    @property
    def failing(self) -> bool:
        """The last attempt to write failed (messages are counted in ``unwritten``)."""
        return self._retry_ns is not None

    def _rotate_for_duration(self, log_ns: int) -> None:
        limit = self.settings.max_seconds
        if limit is None or self._file is None or self._file.first_ns is None:
            return
        if log_ns - self._file.first_ns >= to_ns(limit):
            self._close_file()

    def _open(self) -> McapFile:
        if self._file is None:
            path = self.settings.path(self._index)
            while path.exists() and (self.settings.rotating or self._index > 0):
                self._index += 1  # appeared since (or left by another run): never over it
                path = self.settings.path(self._index)
            if path.exists():
                raise ConfigError(f"{path} exists; give another output name (never overwritten)")
            self._make_room()
            path.parent.mkdir(parents=True, exist_ok=True)
            metadata = {
                "format": FORMAT,
                "time": "log_time = publish_time = epoch_ns + t (the message's own stamp, ns)",
                "epoch_ns": str(self._epoch_ns),
                "file_index": str(self._index),
                "keys": " ".join(self.settings.keys),
                "image_every": str(self.settings.image_every),
                "schemas": json.dumps({name: cls.VERSION for name, cls in sorted(BY_SCHEMA.items())}),
            }
            self._file = McapFile(path, chunk_size=self.settings.chunk_size, metadata=metadata)
            self._index += 1
        return self._file

    def _make_room(self) -> None:
        """Delete the oldest files of this recording until a whole new one fits within
        ``max_total_bytes`` (an earlier life's first, then this one's closed files)."""
        while True:
            kept = self._earlier + [p for p in self.closed_files if p not in self.deleted_files]
            used = sum(p.stat().st_size for p in kept if p.exists())
            if not kept or used + self.settings.split_bytes <= self.settings.max_total_bytes:
                return
            oldest = kept[0]
            oldest.unlink(missing_ok=True)
            if self._earlier and self._earlier[0] == oldest:
                self._earlier.pop(0)
            self.deleted_files.append(oldest)

    def flush(self, wall_ns: int | None = None) -> None:
        """Write the open chunk now (a crash then loses nothing recorded so far)."""
        if self._file is not None and self._file.messages:
            try:
                self._file.flush()
            except OSError as exc:
                self._write_failed(exc, time.time_ns() if wall_ns is None else wall_ns)

    def _close_file(self) -> None:
        """Finish the open file; an OSError comes out after the file is closed and listed."""
        if self._file is None:
            return
        out, self._file = self._file, None
        self.closed_files.append(out.path)
        out.close({"messages": str(out.messages), "dropped": json.dumps(dict(self.dropped)),
                   "gaps": json.dumps(dict(self.gaps)), "unwritten": json.dumps(dict(self.unwritten))})

    def close(self) -> list[Path]:
        """Finish the open file (index and summary); the list of every file written and
        kept. A write error on the way is counted (``last_write_error``), not raised."""
        try:
            self._close_file()
        except OSError as exc:
            self.write_errors += 1
            self.last_write_error = f"{self.closed_files[-1]}: {exc.strerror or exc}"
        return [p for p in self.closed_files if p not in self.deleted_files]
