"""Raw streams of one episode in MCAP: append-only, flushed at least once a second, readable when cut.

The writer uses the `mcap` package without chunking: every record (schema, channel, message) is
written to the data section as it comes, so the file is a valid prefix of an MCAP file at any
moment. A chunked writer keeps up to a whole chunk (1 MiB by default) in memory and writes it only
when the chunk is full or the file is closed: a crash would lose all of it. The bytes of the
messages are kept in a small buffer of our own and handed to the operating system (`write(2)`)
whenever the data time (`t_host_s`) or the wall time since the last hand-over reaches
`flush_interval_s`; a background thread does it too when the caller goes quiet, and makes the file
durable (`fsync`) every `fsync_interval_s`. A process killed with SIGKILL therefore loses at most
the last `flush_interval_s` of data; `close()` writes the MCAP summary and footer.

Messages are JSON objects (message encoding "json") with a JSON Schema per channel (schema
encoding "jsonschema"), which Foxglove and the `mcap` tools read. Log time = publish time = host
time (`t_host_s`) in ns; every message also carries `t_host_s` itself. Non-finite numbers are
written as null; bytes as base64 strings (schema `contentEncoding: base64`).

`read_raw` reads a file up to its last complete record, whether it was closed or cut off.
"""

from __future__ import annotations

import base64
import json
import math
import os
import struct
import threading
import time
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from io import BytesIO
from pathlib import Path
from typing import Any

import numpy as np

from hapctl.errors import DataError
from hapctl.runs._fs import StoreWriteError

MCAP_MAGIC = b"\x89MCAP0\r\n"
PROFILE = ""  # no ROS profile: plain JSON messages
_NUMBER = {"type": "number"}
_NUMBER_OR_NULL = {"type": ["number", "null"]}
_INTEGER = {"type": "integer"}

# Documented schemas of the known topics (units in the descriptions). Extra fields of a record
# are added to its channel's schema with inferred types.
KNOWN_TOPICS: dict[str, dict[str, Any]] = {
    "/gantry/command": {
        "title": "hapctl.GantryCommand",
        "description": "One motion command as sent to the gantry (scene frame, mm).",
        "properties": {
            "t_host_s": {**_NUMBER, "description": "host time the command was sent (s)"},
            "t_due_s": {**_NUMBER, "description": "host time the plan meant the target to be reached (s)"},
            "x_mm": {**_NUMBER, "description": "target x in the scene frame (mm)"},
            "y_mm": {**_NUMBER, "description": "target y in the scene frame (mm)"},
            "feed_mm_min": {**_NUMBER, "description": "feed rate (mm/min)"},
        },
    },
    "/gantry/status": {
        "title": "hapctl.GantryStatus",
        "description": "One gantry status report (GRBL '?' reply or the simulator's equivalent).",
        "properties": {
            "t_host_s": {**_NUMBER, "description": "host receive time (s)"},
            "state": {"type": "string", "description": "Idle, Jog, Run, Hold, Alarm, ..."},
            "x_mm": {**_NUMBER, "description": "position x in the scene frame (mm)"},
            "y_mm": {**_NUMBER, "description": "position y in the scene frame (mm)"},
            "z_mm": {**_NUMBER, "description": "position z (mm)"},
            "feed_mm_min": {**_NUMBER, "description": "current feed (mm/min)"},
            "t_query_s": {**_NUMBER_OR_NULL,
                          "description": "host time of the '?' the report answered (s); null if not known"},
        },
        "optional": ["t_query_s"],  # a driver that does not pair reports with their queries
    },
    "/camera/tag": {
        "title": "hapctl.TagObservation",
        "description": "The carriage tag's position on the bed from one camera frame.",
        "properties": {
            "t_host_s": {**_NUMBER, "description": "host receive time of the frame (s)"},
            "t_device_s": {**_NUMBER_OR_NULL, "description": "capture time on the camera clock (s); null if unknown"},
            "frame_index": {**_INTEGER, "description": "camera frame counter"},
            "x_mm": {**_NUMBER, "description": "tag x in the scene frame (mm)"},
            "y_mm": {**_NUMBER, "description": "tag y in the scene frame (mm)"},
            "tag_id": {**_INTEGER, "description": "AprilTag id"},
        },
    },
    "/biotac/frame": {
        "title": "hapctl.TactileFrame",
        "description": "One BioTac sample: 19 electrode impedances.",
        "properties": {
            "seq": {**_INTEGER, "description": "device sequence number (unwrapped)"},
            "t_device_s": {**_NUMBER, "description": "the sensor's own clock (s)"},
            "t_host_s": {**_NUMBER, "description": "host receive time (s)"},
            "counts": {
                "type": "array",
                "items": {"type": "integer", "minimum": 0, "maximum": 4095},
                "minItems": 19,
                "maxItems": 19,
                "description": "electrode impedances, 12-bit counts",
            },
        },
    },
    "/camera/frame": {
        "title": "foxglove.CompressedImage",
        "description": "A camera frame at a reduced rate (Foxglove's CompressedImage, plus host time).",
        "properties": {
            "timestamp": {
                "type": "object",
                "properties": {"sec": _INTEGER, "nsec": _INTEGER},
                "description": "host time of the frame",
            },
            "frame_id": {"type": "string"},
            "data": {"type": "string", "contentEncoding": "base64", "description": "encoded image"},
            "format": {"type": "string", "description": "jpeg, png, webp"},
            "t_host_s": {**_NUMBER, "description": "host receive time (s)"},
            "frame_index": {**_INTEGER, "description": "camera frame counter"},
        },
    },
}


@dataclass(frozen=True)
class RawFileInfo:
    """What `read_raw` found in one MCAP file."""

    path: Path
    n_messages: int
    closed: bool  # the file ends with a footer (its writer was closed)
    truncated: bool  # the last record was cut off (bytes after the last complete record)
    bytes_read: int
    counts: dict[str, int] = field(default_factory=dict)  # messages per topic


def _kind(value: Any) -> str:
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "bool"
    if isinstance(value, int | float):
        return "num"
    if isinstance(value, str):
        return "str"
    if isinstance(value, list):
        return "list"
    if isinstance(value, dict):
        return "obj"
    return "bytes"


def plain(value: Any, where: str) -> Any:
    """`value` as JSON-ready plain data: numpy to Python, non-finite to None, bytes to base64."""
    if value is None or isinstance(value, bool | str):
        return value
    if isinstance(value, int):
        return value
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, np.ndarray):
        kind = value.dtype.kind
        if kind not in "biuf":
            raise DataError(f"{where}: arrays must be numeric, got dtype {value.dtype}")
        if kind == "f" and not np.isfinite(value).all():
            return plain(value.tolist(), where)  # NaN/inf -> None, element by element
        return value.tolist()
    if isinstance(value, np.generic):
        return plain(value.item(), where)
    if isinstance(value, bytes | bytearray | memoryview):
        return base64.b64encode(bytes(value)).decode("ascii")
    if isinstance(value, list | tuple):
        if all(type(v) is int for v in value):  # the common case (counts): nothing to convert
            return list(value)
        return [plain(v, f"{where}[{i}]") for i, v in enumerate(value)]
    if isinstance(value, Mapping):
        out = {}
        for k, v in value.items():
            if not isinstance(k, str):
                raise DataError(f"{where}: keys must be strings, got {k!r}")
            out[k] = plain(v, f"{where}.{k}")
        return out
    raise DataError(f"{where}: cannot store a {type(value).__name__} (plain numbers, strings, lists only)")


def _infer_schema(value: Any, raw: Any) -> dict[str, Any]:
    if isinstance(raw, bytes | bytearray | memoryview):
        return {"type": "string", "contentEncoding": "base64"}
    kind = _kind(value)
    if kind == "null":
        return dict(_NUMBER_OR_NULL)
    if kind == "bool":
        return {"type": "boolean"}
    if kind == "num":
        return dict(_NUMBER_OR_NULL) if isinstance(raw, float) else dict(_NUMBER)
    if kind == "str":
        return {"type": "string"}
    if kind == "list":
        if value and all(_kind(v) in ("num", "null") for v in value):
            return {"type": "array", "items": dict(_NUMBER_OR_NULL)}
        return {"type": "array"}
    return {"type": "object"}


@dataclass
class _Channel:
    channel_id: int
    keys: tuple[str, ...]
    kinds: dict[str, str]
    sequence: int = 0


class _Sink:
    """A file written through a buffer that we hand to the OS when told (mcap needs write/tell)."""

    def __init__(self, path: Path) -> None:
        self.path = path
        try:
            self._fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        except FileExistsError as exc:
            raise DataError(f"raw file {path} exists already (is the episode open twice?)") from exc
        self._buf = bytearray()
        self._written = 0
        self._unsynced = False

    def write(self, data: bytes) -> int:
        self._buf += data
        return len(data)

    def tell(self) -> int:
        return self._written + len(self._buf)

    @property
    def pending(self) -> int:
        return len(self._buf)

    def flush(self) -> None:
        view = memoryview(self._buf)
        try:
            while view:
                n = os.write(self._fd, view)
                view = view[n:]
                self._written += n
        except OSError as exc:
            raise StoreWriteError(exc.errno, f"writing {self.path}: {exc.strerror}") from exc
        finally:
            done = len(self._buf) - len(view)
            view.release()
            del self._buf[:done]
        self._unsynced = True

    def fsync(self) -> None:
        """fsync what was handed to the OS (does not touch the buffer: no lock needed against
        writers, only against `close`)."""
        if self._unsynced and self._fd >= 0:
            self._unsynced = False
            try:
                os.fsync(self._fd)
            except OSError as exc:
                self._unsynced = True
                raise StoreWriteError(exc.errno, f"syncing {self.path}: {exc.strerror}") from exc

    def close(self) -> None:
        try:
            self.flush()
            self.fsync()
        finally:
            os.close(self._fd)
            self._fd = -1


class RawWriter:
    """Append the raw streams of one episode to an MCAP file (thread-safe; a context manager).

    `write(topic, t_host_s, record)` takes a dict of plain numbers, strings and lists (numpy arrays
    and scalars are converted); a topic's first record fixes its fields, and every later record on
    that topic must have the same fields with values of the same kinds. Data is handed to the OS
    at least every `flush_interval_s` of data time or wall time, fsynced every `fsync_interval_s`.
    """

    def __init__(
        self,
        path: str | Path,
        *,
        flush_interval_s: float = 0.5,
        fsync_interval_s: float = 1.0,
        frame_interval_s: float = 1.0,
        metadata: Mapping[str, str] | None = None,
    ) -> None:
        from mcap.writer import CompressionType, IndexType, Writer

        from hapctl import __version__

        self.path = Path(path)
        self.flush_interval_s = float(flush_interval_s)
        self.fsync_interval_s = float(fsync_interval_s)
        self.frame_interval_s = float(frame_interval_s)
        self._sink = _Sink(self.path)
        self._writer = Writer(
            self._sink,  # type: ignore[arg-type]
            compression=CompressionType.NONE,
            index_types=IndexType.NONE,
            use_chunking=False,
            use_statistics=True,
            use_summary_offsets=True,
        )
        self._lock = threading.RLock()  # the writer and the buffer
        self._sync_lock = threading.Lock()  # the file descriptor, against close() during fsync
        self._channels: dict[str, _Channel] = {}
        self._closed = False
        self.n_messages = 0
        self._last_flush_data_t: float | None = None
        self._last_flush_wall = time.monotonic()
        self._last_sync_wall = self._last_flush_wall
        self._last_frame_t: float | None = None
        self._writer.start(profile=PROFILE, library=f"hapctl/{__version__}")
        if metadata:
            self._writer.add_metadata("hapctl", {str(k): str(v) for k, v in metadata.items()})
        self._sink.flush()
        self._sink.fsync()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._background, name=f"raw-flush:{self.path.name}", daemon=True)
        self._thread.start()

    # -- writing --------------------------------------------------------------------------------

    def _channel(self, topic: str, record: Mapping[str, Any], converted: dict[str, Any]) -> _Channel:
        known = KNOWN_TOPICS.get(topic)
        props: dict[str, Any] = {}
        if known is not None:
            optional = {"t_host_s", *known.get("optional", ())}
            missing = [k for k in known["properties"] if k not in converted and k not in optional]
            if missing:
                raise DataError(f"{topic}: record lacks field(s) {', '.join(missing)}")
            props.update(known["properties"])
        for key, value in converted.items():
            if key not in props:
                props[key] = _infer_schema(value, record.get(key))
        title = str(known["title"]) if known else f"hapctl.raw{topic.replace('/', '.')}"
        schema = {
            "$schema": "https://json-schema.org/draft/2020-12/schema",
            "title": title,
            "description": known["description"] if known else f"raw records of {topic}",
            "type": "object",
            "properties": {k: props[k] for k in converted},
            "required": list(converted),
        }
        schema_id = self._writer.register_schema(
            name=title, encoding="jsonschema", data=json.dumps(schema).encode()
        )
        channel_id = self._writer.register_channel(topic=topic, message_encoding="json", schema_id=schema_id)
        kinds = {k: _kind(v) for k, v in converted.items()}
        return _Channel(channel_id=channel_id, keys=tuple(converted), kinds=kinds)

    def write(self, topic: str, t_host_s: float, record: Mapping[str, Any]) -> None:
        """Append one record to `topic` at host time `t_host_s` (s, finite, >= 0)."""
        if not isinstance(topic, str) or not topic.startswith("/"):
            raise DataError(f"raw topic must be a string starting with '/', got {topic!r}")
        t = float(t_host_s)
        if not math.isfinite(t) or t < 0:
            raise DataError(f"{topic}: t_host_s must be finite and >= 0, got {t_host_s!r}")
        if not isinstance(record, Mapping):
            raise DataError(f"{topic}: a record must be a dict, got {type(record).__name__}")
        converted = plain(record, topic)
        if "t_host_s" in converted:
            given = converted["t_host_s"]
            if given is None or abs(float(given) - t) > 1e-9 * max(1.0, abs(t)):
                raise DataError(f"{topic}: record t_host_s={given!r} differs from the write time {t!r}")
        converted["t_host_s"] = t
        log_time = round(t * 1e9)
        with self._lock:
            if self._closed:
                raise DataError(f"raw writer {self.path.name} is closed")
            ch = self._channels.get(topic)
            if ch is None:
                ch = self._channel(topic, record, converted)
                self._channels[topic] = ch
            else:
                if len(converted) != len(ch.keys) or any(k not in converted for k in ch.keys):
                    raise DataError(
                        f"{topic}: record fields {sorted(converted)} differ from the topic's "
                        f"fields {sorted(ch.keys)}"
                    )
                for key in ch.keys:
                    kind, want = _kind(converted[key]), ch.kinds[key]
                    if kind != want and not {kind, want} <= {"num", "null"}:
                        raise DataError(f"{topic}.{key}: expected a {want} value, got {converted[key]!r}")
                converted = {k: converted[k] for k in ch.keys}
            data = json.dumps(converted, separators=(",", ":"), allow_nan=False).encode()
            self._writer.add_message(
                channel_id=ch.channel_id, log_time=log_time, publish_time=log_time, data=data, sequence=ch.sequence
            )
            ch.sequence += 1
            self.n_messages += 1
            if self._last_flush_data_t is None:
                self._last_flush_data_t = t
            now = time.monotonic()
            if (
                t - self._last_flush_data_t >= self.flush_interval_s
                or now - self._last_flush_wall >= self.flush_interval_s
                or self._sink.pending > (1 << 20)
            ):
                self._flush_locked(t, now)

    def write_frame(
        self, t_host_s: float, image: bytes | np.ndarray, *, frame_index: int = -1, fmt: str = "jpeg",
        frame_id: str = "camera",
    ) -> bool:
        """Write a camera frame on /camera/frame (Foxglove CompressedImage) if at least
        `frame_interval_s` has passed since the last one; return whether it was written. `image` is
        the encoded bytes, or an image array that is encoded here as `fmt` with OpenCV."""
        t = float(t_host_s)
        if self._last_frame_t is not None and t - self._last_frame_t < self.frame_interval_s:
            return False
        if isinstance(image, np.ndarray):
            import cv2

            ok, enc = cv2.imencode("." + ("jpg" if fmt == "jpeg" else fmt), image)
            if not ok:
                raise DataError(f"/camera/frame: OpenCV could not encode the frame as {fmt}")
            data = enc.tobytes()
        else:
            data = bytes(image)
        ns = round(t * 1e9)
        record = {
            "timestamp": {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000},
            "frame_id": frame_id,
            "data": data,
            "format": fmt,
            "frame_index": int(frame_index),
        }
        self.write("/camera/frame", t, record)
        self._last_frame_t = t
        return True

    # -- flushing -------------------------------------------------------------------------------

    def _flush_locked(self, t: float | None = None, now: float | None = None) -> None:
        self._sink.flush()
        self._last_flush_wall = time.monotonic() if now is None else now
        if t is not None:
            self._last_flush_data_t = t

    def flush(self) -> None:
        """Hand everything written so far to the OS (it then survives the process being killed)."""
        with self._lock:
            if not self._closed:
                self._flush_locked()

    def sync(self) -> None:
        """Flush and fsync (survives a power cut too)."""
        with self._lock:
            if self._closed:
                return
            self._flush_locked()
        self._fsync()

    def _fsync(self) -> None:
        with self._sync_lock:  # only against close(): writers keep going during an fsync
            if not self._closed:
                self._sink.fsync()
                self._last_sync_wall = time.monotonic()

    def _background(self) -> None:
        period = max(0.05, min(self.flush_interval_s, self.fsync_interval_s) / 2)
        while not self._stop.wait(period):
            try:
                with self._lock:
                    if self._closed:
                        return
                    now = time.monotonic()
                    if now - self._last_flush_wall >= self.flush_interval_s and self._sink.pending:
                        self._flush_locked(now=now)
                if now - self._last_sync_wall >= self.fsync_interval_s:
                    self._fsync()
            except OSError:  # reported to the caller by its next write/flush/close
                return

    # -- closing --------------------------------------------------------------------------------

    @property
    def closed(self) -> bool:
        return self._closed

    def close(self) -> None:
        """Write the MCAP summary and footer, fsync and close (idempotent)."""
        with self._lock, self._sync_lock:
            if self._closed:
                return
            self._closed = True
            self._stop.set()
            try:
                self._writer.finish()
            finally:
                self._sink.close()
        if self._thread is not threading.current_thread():
            self._thread.join(timeout=5)

    def __enter__(self) -> RawWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# -- reading ------------------------------------------------------------------------------------


def _records(path: Path) -> tuple[list[tuple[int, bytes]], bool, bool, int]:
    """The complete (opcode, body) records of an MCAP file, whether it was closed, whether it was
    cut off inside a record, and the bytes read."""
    from mcap.opcode import Opcode

    data = path.read_bytes()
    if len(data) < len(MCAP_MAGIC):
        return [], False, len(data) > 0, 0
    if data[: len(MCAP_MAGIC)] != MCAP_MAGIC:
        raise DataError(f"{path}: not an MCAP file (bad magic)")
    pos = len(MCAP_MAGIC)
    out: list[tuple[int, bytes]] = []
    closed = False
    while pos + 9 <= len(data):
        opcode, length = struct.unpack_from("<BQ", data, pos)
        end = pos + 9 + length
        if end > len(data):
            break
        out.append((opcode, data[pos + 9 : end]))
        pos = end
        if opcode == Opcode.FOOTER:
            closed = data[pos : pos + len(MCAP_MAGIC)] == MCAP_MAGIC
            if closed:
                pos += len(MCAP_MAGIC)
            break
    return out, closed, pos < len(data) and not closed, pos


def read_messages(
    path: str | Path, topics: Iterable[str] | None = None
) -> tuple[dict[str, list[tuple[int, dict[str, Any]]]], RawFileInfo]:
    """Decoded messages per topic, `(log_time_ns, payload)` in file order, and file info.

    Reads a closed file or a cut-off one up to its last complete record; the schemas of the
    channels decide which fields hold base64 bytes (decoded back to bytes)."""
    from mcap.data_stream import ReadDataStream
    from mcap.opcode import Opcode
    from mcap.records import Channel, Message, Schema

    p = Path(path)
    records, closed, truncated, nbytes = _records(p)
    wanted = None if topics is None else set(topics)
    schemas: dict[int, dict[str, Any]] = {}
    channels: dict[int, tuple[str, set[str]]] = {}
    out: dict[str, list[tuple[int, dict[str, Any]]]] = {}
    counts: dict[str, int] = {}
    for opcode, body in records:
        stream = ReadDataStream(BytesIO(body))
        if opcode == Opcode.SCHEMA:
            sch = Schema.read(stream)
            try:
                schemas[sch.id] = json.loads(sch.data) if sch.encoding == "jsonschema" else {}
            except ValueError:
                schemas[sch.id] = {}
        elif opcode == Opcode.CHANNEL:
            ch = Channel.read(stream)
            props = schemas.get(ch.schema_id, {}).get("properties", {})
            b64 = {k for k, v in props.items() if isinstance(v, dict) and v.get("contentEncoding") == "base64"}
            channels[ch.id] = (ch.topic, b64)
            counts.setdefault(ch.topic, 0)
            if wanted is None or ch.topic in wanted:
                out.setdefault(ch.topic, [])
        elif opcode == Opcode.MESSAGE:
            msg = Message.read(stream, len(body))
            if msg.channel_id not in channels:
                continue
            topic, b64 = channels[msg.channel_id]
            counts[topic] += 1
            if wanted is not None and topic not in wanted:
                continue
            try:
                payload = json.loads(msg.data)
            except ValueError:
                continue  # not ours: skip rather than fail the whole file
            for key in b64:
                if isinstance(payload.get(key), str):
                    payload[key] = base64.b64decode(payload[key])
            out[topic].append((msg.log_time, payload))
    info = RawFileInfo(
        path=p, n_messages=sum(counts.values()), closed=closed, truncated=truncated,
        bytes_read=nbytes, counts=counts,
    )
    return out, info


def _column(values: list[Any]) -> np.ndarray:
    kinds = {_kind(v) for v in values} - {"null"}
    if not values:
        return np.zeros(0)
    if kinds <= {"num"} and kinds:
        if all(isinstance(v, int) for v in values):
            return np.asarray(values, dtype=np.int64)
        return np.asarray([np.nan if v is None else v for v in values], dtype=np.float64)
    if not kinds:
        return np.full(len(values), np.nan)
    if kinds == {"bool"}:
        return np.asarray(values, dtype=bool)
    if kinds == {"str"}:
        return np.asarray(values, dtype=str)
    if kinds == {"list"}:
        lengths = {len(v) for v in values}
        flat_kinds = {_kind(x) for v in values for x in v} - {"null"}
        if len(lengths) == 1 and flat_kinds <= {"num"}:
            if all(isinstance(x, int) for v in values for x in v):
                return np.asarray(values, dtype=np.int64)
            return np.asarray([[np.nan if x is None else x for x in v] for v in values], dtype=np.float64)
    arr = np.empty(len(values), dtype=object)
    arr[:] = values
    return arr


def to_columns(messages: list[tuple[int, dict[str, Any]]]) -> dict[str, np.ndarray]:
    """Messages of one topic as columns: one array per field (nested objects as 'a.b'), plus
    `log_time_ns`. Numbers become float64 (null -> nan) or int64, equal-length number lists 2-D
    arrays, strings str arrays, anything else object arrays."""
    cols: dict[str, list[Any]] = {"log_time_ns": [t for t, _ in messages]}

    def add(prefix: str, payload: dict[str, Any], i: int) -> None:
        for key, value in payload.items():
            name = f"{prefix}{key}"
            if isinstance(value, dict):
                add(name + ".", value, i)
            else:
                col = cols.setdefault(name, [None] * i)
                col.append(value)

    for i, (_, payload) in enumerate(messages):
        add("", payload, i)
        for col in cols.values():
            if len(col) < i + 1:
                col.append(None)
    return {k: _column(v) for k, v in cols.items()}


def read_raw(path: str | Path, topics: Iterable[str] | None = None) -> tuple[dict[str, dict[str, np.ndarray]], RawFileInfo]:
    """Columns per topic (`dict[topic, dict[field, ndarray]]`) of an MCAP file, and file info."""
    messages, info = read_messages(path, topics)
    return {topic: to_columns(msgs) for topic, msgs in messages.items()}, info
