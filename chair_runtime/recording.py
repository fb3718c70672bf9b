"""Session recording: MCAP files readable by Foxglove and Lichtblick, and one reader for all.

Scans, poses, particles and camera frames are Foxglove's well-known messages in protobuf, with
Foxglove's own schemas (:mod:`chair_runtime.well_known`: a beam without a return stays
``+inf``); Tandem's own messages are JSON with the pydantic JSON schemas of
:mod:`chair_runtime.protocol`. Logs written before the protobuf channels (JSON everywhere) open
as they always did.

A log survives a kill. The writer ends a chunk at least every CHUNK_SECONDS of log time (or
CHUNK_SIZE bytes, whichever comes first) and hands it to the operating system at once, so a
SIGKILL or a crash loses only the open chunk: under half a second of the session. It writes to
``NAME.partial`` beside the log and renames that to ``NAME`` only when the file is finished, never
over a file already there (see :class:`SessionWriter`). The reader opens a log cut short (no
summary, a truncated last chunk) by reading it as a stream up to the cut, and says so
(:attr:`SessionLog.recovered`, and a :class:`RecoveredLogWarning`).
"""

from __future__ import annotations

import json
import contextlib
import os
import signal
import struct
import threading
import typing
import warnings
from collections import defaultdict
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from enum import Enum
from pathlib import Path
from typing import IO, Any

import numpy as np
from mcap.exceptions import McapError
from mcap.reader import NonSeekingReader, make_reader
from mcap.writer import CompressionType, Writer

from tandem.chair_runtime.protocol import ChairSample, HapticsSample, LapEvent, Message, SessionInfo
from tandem.chair_runtime import well_known
from tandem.chair_runtime.scan import LaserScan
from tandem.common.errors import InputError, InputWarning, make_parent

CHUNK_SECONDS = 0.5  # a chunk ends once it spans this much log time: what a kill may lose
CHUNK_SIZE = 64 * 1024  # … or holds this many bytes (≈ 0.75 s of a 20 Hz session with scans)
PARTIAL_SUFFIX = ".partial"  # a log being written (or left by a killed run) is NAME.mcap.partial
_MESSAGE_OVERHEAD = 31  # bytes of an MCAP message record besides its data

# Topics of a session log.
TOPIC_SESSION = "/tandem/session"
TOPIC_HAPTICS = "/tandem/haptics"
TOPIC_CHAIR = "/tandem/chair"
TOPIC_LAPS = "/tandem/laps"
TOPIC_SCAN = "/scan"
TOPIC_POSE = "/pose/ground_truth"
TOPIC_AMCL_POSE = "/amcl/pose"
TOPIC_PARTICLES = "/amcl/particles"
TOPIC_CAMERA = "/camera/front/compressed"

def _numbered(path: Path, k: int) -> Path:
    """``a.mcap`` → ``a-2.mcap`` (k = 2): the chair's next name when a recording's is taken."""
    return path if k == 1 else path.with_name(f"{path.stem}-{k}{path.suffix}")


def _partial_name(path: Path, k: int) -> Path:
    """``a.mcap`` → ``a.mcap.partial``, then ``a.mcap.2.partial`` … (a killed run's is never reused)."""
    return path.with_name(f"{path.name}{PARTIAL_SUFFIX}" if k == 1 else f"{path.name}.{k}{PARTIAL_SUFFIX}")


@contextlib.contextmanager
def _signals_held() -> Iterator[None]:
    """Hold SIGINT and SIGTERM while a chunk or the summary is written (a few ms), so that the
    KeyboardInterrupt they raise never lands between a chunk and its index; they are delivered
    right after. Main thread only: the others never see those signals' Python handlers."""
    if not hasattr(signal, "pthread_sigmask") or threading.current_thread() is not threading.main_thread():
        yield
        return
    held = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT, signal.SIGTERM})
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, held)


def _move_no_clobber(src: Path, dst: Path) -> bool:
    """Rename ``src`` to ``dst`` unless ``dst`` exists (False then, and ``src`` is kept)."""
    try:
        os.link(src, dst)  # atomic: fails if dst exists, however recently it appeared
    except FileExistsError:
        return False
    except OSError:  # no hard links on this file system (FAT, some network shares): check, then rename
        if dst.exists():
            return False
        os.rename(src, dst)
        return True
    os.unlink(src)
    return True


class SessionWriter:
    """Writes one session to an MCAP file. Use as a context manager so the file is finished.

    The file is written as ``path.partial`` (``path.2.partial`` … if a killed run left one: that
    is never overwritten) in the same folder, and renamed to ``path`` by :meth:`close`. What
    happens when ``path`` exists is ``exist``:

    - ``"error"`` (the default): InputError now; and if ``path`` appears while recording, close
      raises InputError and keeps the finished log under its partial name.
    - ``"replace"``: close replaces ``path`` atomically (``os.replace``): the old file stays whole
      until the new one is finished.
    - ``"rename"``: the log goes to ``path-2``, ``path-3`` … instead, both now and at close (the
      chair: a recording is never lost to a name clash). :attr:`path` is the name in use.

    Nothing is ever written over an existing file by a run that does not finish. The rename at
    close is ``os.link`` + unlink: the link fails if the name exists, so even a file created a
    moment before is never clobbered (where the file system has no hard links, an exists check
    then ``os.rename``, racy only within that moment).

    Each chunk is ended (and flushed to the OS) once it spans ``chunk_seconds`` of log time or
    holds ``chunk_size`` bytes: a kill loses at most the open chunk.
    """

    def __init__(self, path: str | Path, info: SessionInfo, *, chunk_size: int = CHUNK_SIZE,
                 chunk_seconds: float = CHUNK_SECONDS, exist: str = "error") -> None:
        if exist not in ("error", "replace", "rename"):
            raise ValueError(f"exist: 'error', 'replace' or 'rename', got {exist!r}")
        self.path = self._asked = Path(path)
        self._exist = exist
        make_parent(self.path)
        if exist == "rename":
            self.path = next(_numbered(self.path, k) for k in range(1, 10_000) if not _numbered(self.path, k).exists())
        elif exist == "error" and self.path.exists():
            raise InputError(f"{self.path} exists; not writing over it")
        self.partial, self._stream = self._open_partial()
        self._chunk_size, self._chunk_ns = chunk_size, int(chunk_seconds * 1e9)
        self._chunk_start: int | None = None  # log time of the open chunk's first message
        self._chunk_bytes = 0
        # the Writer's own size rule is only a backstop: every chunk ends in _end_chunk, which flushes
        self._writer = Writer(self._stream, chunk_size=4 * chunk_size, compression=CompressionType.ZSTD)
        self._writer.start(profile="", library="tandem")
        self._channels: dict[tuple[str, tuple[tuple[str, str], ...]], int] = {}
        self._schemas: dict[str, int] = {}
        self._writer.add_metadata("tandem.session", {k: str(v) for k, v in info.model_dump(mode="json").items()})
        self.write_message(TOPIC_SESSION, info, t=0.0)

    def _open_partial(self) -> tuple[Path, IO[bytes]]:
        for k in range(1, 10_000):
            partial = _partial_name(self.path, k)
            try:
                return partial, open(partial, "xb")  # exclusive: a killed run's partial is kept
            except FileExistsError:
                continue
            except OSError as exc:
                raise InputError(f"{partial}: cannot write ({exc.strerror or exc})") from None
        raise InputError(f"{self.path}: too many partial logs beside it; remove some")

    # -- channels -------------------------------------------------------------------------
    def _channel(self, topic: str, schema_name: str, schema: Callable[[], dict] | None,
                 metadata: dict[str, str] | None = None) -> int:
        """The topic's channel, registered on first use: JSON with ``schema`` (a factory, so that a
        pydantic schema is generated once per file, not once per message), or, with None, one of
        Foxglove's protobuf messages. A scan channel's metadata is its range window; a scan with
        another window gets a channel of its own (MCAP allows several per topic)."""
        key = (topic, tuple(sorted((metadata or {}).items())))
        if key not in self._channels:
            if schema_name not in self._schemas:
                if schema is None:
                    encoding, data = "protobuf", well_known.descriptor_set(schema_name)
                else:
                    encoding, data = "jsonschema", json.dumps(schema()).encode()
                self._schemas[schema_name] = self._writer.register_schema(name=schema_name, encoding=encoding, data=data)
            self._channels[key] = self._writer.register_channel(
                topic=topic, message_encoding="json" if schema is not None else "protobuf",
                schema_id=self._schemas[schema_name], metadata=metadata or {},
            )
        return self._channels[key]

    def _write(self, topic: str, schema_name: str, schema: Callable[[], dict] | None, data: bytes, t: float,
               metadata: dict[str, str] | None = None) -> None:
        channel = self._channel(topic, schema_name, schema, metadata)
        ns = int(round(t * 1e9))
        if self._chunk_start is not None and ns - self._chunk_start >= self._chunk_ns:
            self._end_chunk()
        self._writer.add_message(channel, log_time=ns, publish_time=ns, data=data)
        if self._chunk_start is None:
            self._chunk_start = ns
        self._chunk_bytes += len(data) + _MESSAGE_OVERHEAD
        if self._chunk_bytes >= self._chunk_size:
            self._end_chunk()

    def _end_chunk(self) -> None:
        """Write the open chunk and hand it to the OS (not fsync: a killed process loses nothing
        the kernel holds; a power cut is another matter)."""
        with _signals_held():
            self._writer.flush()
        self._chunk_start, self._chunk_bytes = None, 0

    # -- messages -------------------------------------------------------------------------
    def write_message(self, topic: str, message: Message, *, t: float) -> None:
        # pydantic's own JSON serialiser: ~8× faster than model_dump + json.dumps, same JSON.
        self._write(topic, message.schema_name, message.json_schema, message.model_dump_json().encode(), t)

    def write_scan(self, topic: str, scan: LaserScan) -> None:
        data, window = well_known.encode_scan(scan)
        self._write(topic, well_known.SCAN, None, data, scan.stamp, metadata=window)

    def write_pose(self, topic: str, pose: np.ndarray, *, t: float, frame_id: str = "map") -> None:
        self._write(topic, well_known.POSE, None, well_known.encode_pose(pose, t=t, frame_id=frame_id), t)

    def write_poses(self, topic: str, poses: np.ndarray, *, t: float, frame_id: str = "map") -> None:
        self._write(topic, well_known.POSES, None, well_known.encode_poses(poses, t=t, frame_id=frame_id), t)

    def write_jpeg(self, topic: str, jpeg: bytes, *, t: float, frame_id: str = "camera_front") -> None:
        self._write(topic, well_known.IMAGE, None, well_known.encode_jpeg(jpeg, t=t, frame_id=frame_id), t)

    def close(self) -> None:
        """Finish the file (summary, footer) and rename it to :attr:`path`. If finishing fails the
        partial file is left as it is: every reader recovers it."""
        if self._stream.closed:
            return
        try:
            with _signals_held():
                self._writer.finish()
        finally:
            self._stream.close()
        self._publish()

    def _publish(self) -> None:
        if self._exist == "replace":
            os.replace(self.partial, self.path)
            return
        names = [self.path] if self._exist == "error" else (_numbered(self._asked, k) for k in range(1, 10_000))
        for name in names:
            if _move_no_clobber(self.partial, name):
                self.path = name
                return
        raise InputError(f"{self.path} appeared while recording; not writing over it: the log is {self.partial}")

    def __enter__(self) -> SessionWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# ------------------------------------------------------------------------------------------
# Reading
# ------------------------------------------------------------------------------------------
@dataclass
class SessionLog:
    """A whole session in memory, columnar: what review, metrics and training read."""

    path: Path
    info: SessionInfo
    haptics: dict[str, np.ndarray]
    chair: dict[str, np.ndarray]
    laps: list[LapEvent]
    scans: Sequence[LaserScan] = field(default_factory=list)
    poses: dict[str, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)  # topic → (t, poses)
    particles: list[tuple[float, np.ndarray]] = field(default_factory=list)
    camera: list[tuple[float, bytes]] = field(default_factory=list)
    topics: dict[str, int] = field(default_factory=dict)
    recovered: str | None = None  # a log cut short (killed run): what was read of it, else None

    @property
    def scan_times(self) -> np.ndarray:
        if isinstance(self.scans, LazyScans):
            return self.scans.stamps
        return np.array([s.stamp for s in self.scans])


class RecoveredLogWarning(InputWarning):
    """A session log was cut short (its run was killed) and read up to the cut."""


class LazyScans(Sequence):
    """Scans kept as their bytes and decoded when looked at (review opens fast: the scans are
    most of a log's bytes, and a slider shows one at a time)."""

    def __init__(self, path: Path, items: list[tuple[float, _Raw]]) -> None:
        self._path = path
        self._raw = [raw for _, raw in items]
        self.stamps = np.array([t for t, _ in items])
        self._cache: dict[int, LaserScan] = {}

    def __len__(self) -> int:
        return len(self._raw)

    def __getitem__(self, index):  # type: ignore[override]
        if isinstance(index, slice):
            return [self[i] for i in range(*index.indices(len(self)))]
        i = range(len(self))[index]
        if i not in self._cache:
            if len(self._cache) > 256:
                self._cache.clear()
            try:
                self._cache[i] = self._raw[i].decode()
            except (ValueError, KeyError, TypeError) as exc:
                raise InputError(f"{self._path}: bad scan {i}: {exc}".splitlines()[0]) from None
        return self._cache[i]


def _columns(path: Path, topic: str, model: type[Message], rows: list[dict]) -> dict[str, np.ndarray]:
    """Columns of a bulk topic, validated as a whole (per-message pydantic is too slow for
    review): every row must carry the model's fields — a field added since with a default may be
    missing (a log of an older version: the default is what that version did) — and no others, and
    every number be finite."""
    if not rows:
        return {}
    fields = set(model.model_fields)
    defaults = {k: f.default for k, f in model.model_fields.items() if not f.is_required()}
    required = fields - defaults.keys()
    for i, row in enumerate(rows):
        if not required <= row.keys() <= fields:
            bad = sorted((required - row.keys()) | (row.keys() - fields))
            raise InputError(f"{path}: bad message {i} on {topic}: fields {', '.join(bad)} do not match {model.schema_name}")
    enums = {k: e for k, f in model.model_fields.items() if (e := _enum_of(f.annotation)) is not None}
    try:
        columns = {k: np.asarray([r.get(k, defaults.get(k)) for r in rows]) for k in model.model_fields if k not in enums}
    except ValueError as exc:
        raise InputError(f"{path}: bad values on {topic}: {exc}".splitlines()[0]) from None
    for k, enum in enums.items():  # a value of the enum, or "" where the log has none (None)
        values = [r.get(k, defaults.get(k)) for r in rows]
        allowed = {e.value for e in enum}
        bad = next((v for v in values if v is not None and v not in allowed), None)
        if bad is not None:
            raise InputError(f"{path}: bad values on {topic}: field {k} must be one of {', '.join(sorted(allowed))}, "
                             f"got {str(bad)[:40]!r}")
        columns[k] = np.asarray(["" if v is None else v for v in values], dtype=str)
    for k, col in columns.items():
        if k in enums:
            continue
        if col.dtype.kind not in "fiub" or (col.dtype.kind == "f" and not np.isfinite(col).all()):
            raise InputError(f"{path}: bad values on {topic}: field {k} must hold finite numbers")
    return columns


def _enum_of(annotation: object) -> type[Enum] | None:
    """The Enum a field holds (through Annotated and Optional), or None."""
    if isinstance(annotation, type) and issubclass(annotation, Enum):
        return annotation
    for arg in typing.get_args(annotation):
        if (found := _enum_of(arg)) is not None:
            return found
    return None


_READ_ERRORS = (McapError, ValueError, EOFError, OSError, KeyError, struct.error)


@dataclass(frozen=True)
class _Raw:
    """A well-known message's bytes and how its channel encodes them."""

    schema_name: str
    encoding: str
    data: bytes
    metadata: typing.Mapping[str, str]

    def decode(self):  # noqa: ANN201 — see well_known.decode
        return well_known.decode(self.schema_name, self.encoding, self.data, self.metadata)


def _iter_raw(path: Path, cut: list[str] | None = None) -> Iterator[tuple[str, str, bytes, int, Any]]:
    """(topic, schema name, bytes, log time ns, channel) of every message, in file order.

    A file without a readable footer and summary (its writer was killed) is read as a stream up
    to the first record that is cut or does not check out; where it stopped is appended to ``cut``.
    """
    try:
        with open(path, "rb") as stream:
            try:
                reader = make_reader(stream)
                reader.get_summary()  # kept by the reader for iter_messages
            except _READ_ERRORS:
                stream.seek(0)
                yield from _iter_cut(path, stream, cut)
                return
            # written in time order; file order avoids the reader's heap merge (a third of the time)
            for schema, channel, message in reader.iter_messages(log_time_order=False):
                yield channel.topic, (schema.name if schema else ""), message.data, message.log_time, channel
    except FileNotFoundError:
        raise InputError(f"{path}: no such session log") from None
    except _READ_ERRORS as exc:
        raise InputError(f"{path}: not a readable MCAP session log ({exc})") from None


def _iter_cut(path: Path, stream: IO[bytes], cut: list[str] | None) -> Iterator[tuple[str, str, bytes, int, Any]]:
    """The messages of a log cut short, read front to back; chunk CRCs are checked, so a torn
    chunk yields nothing and ends the read."""
    size = os.fstat(stream.fileno()).st_size
    # no record is longer than the file: a torn length field must not make the reader allocate GBs
    messages = NonSeekingReader(stream, validate_crcs=True, record_size_limit=size).iter_messages(log_time_order=False)
    n = 0
    while True:
        try:
            schema, channel, message = next(messages)
        except StopIteration:  # a footer after all (only the summary was bad): nothing was cut
            return
        except Exception as exc:  # noqa: BLE001 — zstd, CRC, struct, EOF …: all mean "cut here"
            if n == 0:
                why = f"{type(exc).__name__} {exc}".strip()
                raise InputError(f"{path}: not a readable MCAP session log (cut before its first chunk: {why})") from None
            if cut is not None:
                cut.append(f"{type(exc).__name__} at byte {stream.tell()} of {size}")
            return
        n += 1
        yield channel.topic, (schema.name if schema else ""), message.data, message.log_time, channel


def read_session(path: str | Path, *, with_camera: bool = False, lazy_scans: bool = False) -> SessionLog:
    """Load a session log; a bad or foreign file raises InputError naming it.

    ``with_camera`` keeps the JPEG frames (skipped otherwise); ``lazy_scans`` keeps the scans as
    bytes decoded on access (for review; analysis wants them decoded up front).
    """
    path = Path(path)
    by_topic: dict[str, list[Any]] = defaultdict(list)
    counts: dict[str, int] = defaultdict(int)
    info: SessionInfo | None = None
    bulk = {TOPIC_HAPTICS: HapticsSample, TOPIC_CHAIR: ChairSample}
    cut: list[str] = []
    last_ns = 0
    for topic, schema_name, raw, log_ns, channel in _iter_raw(path, cut):
        counts[topic] += 1
        last_ns = max(last_ns, log_ns)
        if schema_name == well_known.IMAGE and not with_camera:
            continue
        try:
            if schema_name in well_known.MESSAGES:
                message = _Raw(schema_name, channel.message_encoding, raw, channel.metadata)
                if schema_name == well_known.SCAN and lazy_scans:
                    by_topic[topic].append((log_ns * 1e-9, message))
                else:
                    by_topic[topic].append(message.decode())
                continue
            payload = json.loads(raw)
            if topic == TOPIC_SESSION:
                info = SessionInfo.model_validate(payload)
            elif topic in bulk:
                by_topic[topic].append(payload)
            elif topic == TOPIC_LAPS:
                by_topic[topic].append(LapEvent.model_validate(payload))
        except (ValueError, KeyError, TypeError) as exc:
            raise InputError(f"{path}: bad message on {topic}: {exc}".splitlines()[0]) from None
    if info is None:
        raise InputError(f"{path}: no {TOPIC_SESSION} message; not a Tandem session log")
    recovered = None
    if cut:
        recovered = f"cut short: recovered {sum(counts.values())} messages up to t = {last_ns * 1e-9:.1f} s"
        warnings.warn(f"{path}: {recovered}", RecoveredLogWarning, stacklevel=2)
    poses = {
        topic: (np.array([t for t, _ in items]), np.array([p for _, p in items]).reshape(-1, 3))
        for topic, items in by_topic.items()
        if items and isinstance(items[0], tuple) and isinstance(items[0][1], np.ndarray) and items[0][1].ndim == 1
    }
    return SessionLog(
        path=path,
        info=info,
        haptics=_columns(path, TOPIC_HAPTICS, HapticsSample, by_topic[TOPIC_HAPTICS]),
        chair=_columns(path, TOPIC_CHAIR, ChairSample, by_topic[TOPIC_CHAIR]),
        laps=list(by_topic[TOPIC_LAPS]),
        scans=LazyScans(path, by_topic[TOPIC_SCAN]) if lazy_scans else list(by_topic[TOPIC_SCAN]),
        poses=poses,
        particles=list(by_topic[TOPIC_PARTICLES]),
        camera=list(by_topic[TOPIC_CAMERA]),
        topics=dict(counts),
        recovered=recovered,
    )
