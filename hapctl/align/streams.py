"""Validate device records and turn them into sorted numpy columns.

Records are the plain objects of hapctl.devices (GantryCommand, GantryStatus, TagObservation,
TactileFrame), read by attribute. Each converter

- rejects a record that lacks a field or has a non-finite value, with a DataError naming the
  stream, the record's index in the input and the field;
- sorts the records (commands by due time, status and tags by host time, tactile frames by
  sequence number), so that out-of-order input gives the same columns as sorted input;
- drops exact duplicates (counted in `duplicates`) and rejects two different records with the same
  key (same due time, host time, frame index + tag id, or sequence number);
- rejects clocks that jump: tag frame indices that do not increase with host time, device time
  stamps that go backwards or whose offset to host time changes by more than `clock_jump_s`.

Empty input gives empty columns; the caller decides whether a stream may be empty.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from hapctl.devices import COUNTS_MAX, N_ELECTRODES
from hapctl.errors import DataError

_MISSING = object()


def _read(records: Iterable[Any] | None, stream: str, names: Sequence[str],
          optional: dict[str, Any] | None = None) -> list[tuple]:
    """One tuple per record: the required fields `names`, then the `optional` ones (defaults)."""
    if records is None:
        return []
    if isinstance(records, str | bytes) or not isinstance(records, Iterable):
        raise DataError(f"{stream}: expected a sequence of records, got {type(records).__name__}")
    optional = optional or {}
    rows = []
    for i, rec in enumerate(records):
        row = []
        for name in names:
            value = getattr(rec, name, _MISSING)
            if value is _MISSING:
                raise DataError(f"{stream} record {i} lacks field {name!r}")
            row.append(value)
        for name, default in optional.items():
            row.append(getattr(rec, name, default))
        rows.append(tuple(row))
    return rows


def _float(value: Any, stream: str, i: int, name: str, allow_nan: bool = False) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise DataError(f"{stream} record {i}: {name} is not a number ({value!r})") from None
    if not math.isfinite(v) and not (allow_nan and math.isnan(v)):
        raise DataError(f"{stream} record {i}: {name} is not finite ({v!r})")
    return v


def _int(value: Any, stream: str, i: int, name: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer):
        raise DataError(f"{stream} record {i}: {name} must be an integer, got {value!r}")
    return int(value)


def _dedup(key: np.ndarray, payload: np.ndarray, order: np.ndarray, stream: str,
           keyname: str) -> tuple[np.ndarray, int]:
    """Indices (into the sorted arrays) to keep; raise on conflicting duplicates."""
    n = len(key)
    if n == 0:
        return np.zeros(0, dtype=int), 0
    same = np.all(key[1:] == key[:-1], axis=1) if key.ndim == 2 else key[1:] == key[:-1]
    keep = np.ones(n, dtype=bool)
    dups = 0
    for j in np.flatnonzero(same) + 1:
        a, b = payload[j - 1], payload[j]
        if np.array_equal(a, b, equal_nan=True):
            keep[j] = False
            dups += 1
        else:
            k = key[j]
            raise DataError(
                f"{stream}: records {order[j - 1]} and {order[j]} have the same {keyname} "
                f"({np.array2string(np.asarray(k), precision=6)}) but different values"
            )
    return np.flatnonzero(keep), dups


@dataclass(frozen=True)
class CommandColumns:
    """Jog commands sorted by due time."""

    t_host_s: np.ndarray  # (N,) send time
    t_due_s: np.ndarray  # (N,) planned arrival time
    pos_mm: np.ndarray  # (N, 2) target
    feed_mm_min: np.ndarray  # (N,)
    duplicates: int = 0

    def __len__(self) -> int:
        return len(self.t_due_s)


@dataclass(frozen=True)
class StatusColumns:
    """Status reports sorted by host (receive) time."""

    t_host_s: np.ndarray  # (N,)
    pos_mm: np.ndarray  # (N, 2)
    t_query_s: np.ndarray  # (N,) host time of the query each report answered; nan where unknown
    duplicates: int = 0

    def __len__(self) -> int:
        return len(self.t_host_s)


@dataclass(frozen=True)
class TagColumns:
    """Tag observations sorted by host (arrival) time."""

    t_host_s: np.ndarray  # (N,)
    t_device_s: np.ndarray  # (N,) nan where unknown
    frame_index: np.ndarray  # (N,) int
    tag_id: np.ndarray  # (N,) int
    pos_mm: np.ndarray  # (N, 2)
    duplicates: int = 0

    def __len__(self) -> int:
        return len(self.t_host_s)


@dataclass(frozen=True)
class TactileColumns:
    """BioTac frames sorted by sequence number."""

    seq: np.ndarray  # (N,) int
    t_device_s: np.ndarray  # (N,)
    t_host_s: np.ndarray  # (N,) receive time
    counts: np.ndarray  # (N, 19) int
    crc_dropped: np.ndarray  # (N,) frames dropped for a bad CRC just before this one
    crc_bad: np.ndarray  # (N,) bool: this frame was kept although its CRC failed
    duplicates: int = 0

    def __len__(self) -> int:
        return len(self.seq)


def command_columns(records: Iterable[Any] | None) -> CommandColumns:
    rows = _read(records, "commands", ("t_host_s", "t_due_s", "x_mm", "y_mm", "feed_mm_min"))
    names = ("t_host_s", "t_due_s", "x_mm", "y_mm", "feed_mm_min")
    a = np.array([[_float(v, "commands", i, n) for v, n in zip(r, names, strict=True)]
                  for i, r in enumerate(rows)], dtype=float).reshape(-1, 5)
    for i in np.flatnonzero(a[:, 4] < 0):
        raise DataError(f"commands record {i}: feed_mm_min is negative ({a[i, 4]!r})")
    return _commands_from_array(a)


def _commands_from_array(a: np.ndarray, dups0: int = 0) -> CommandColumns:
    order = np.lexsort((a[:, 0], a[:, 1]))
    a = a[order]
    keep, dups = _dedup(a[:, 1], a, order, "commands", "t_due_s")
    a = a[keep]
    return CommandColumns(a[:, 0].copy(), a[:, 1].copy(), a[:, 2:4].copy(), a[:, 4].copy(),
                          dups + dups0)


def status_columns(records: Iterable[Any] | None) -> StatusColumns:
    """Status reports; `t_query_s` (the query a report answered) is optional, nan if absent."""
    rows = _read(records, "status", ("t_host_s", "x_mm", "y_mm"), {"t_query_s": math.nan})
    names = ("t_host_s", "x_mm", "y_mm")
    a = np.empty((len(rows), 4))
    for i, r in enumerate(rows):
        a[i, :3] = [_float(v, "status", i, n) for v, n in zip(r[:3], names, strict=True)]
        a[i, 3] = math.nan if r[3] is None else _float(r[3], "status", i, "t_query_s", allow_nan=True)
    bad = np.isfinite(a[:, 3]) & (a[:, 3] > a[:, 0])
    if bad.any():
        i = int(np.argmax(bad))
        raise DataError(f"status record {i}: t_query_s {a[i, 3]!r} is after its arrival "
                        f"t_host_s {a[i, 0]!r}")
    return _status_from_array(a)


def _status_from_array(a: np.ndarray, dups0: int = 0) -> StatusColumns:
    order = np.argsort(a[:, 0], kind="stable")
    a = a[order]
    keep, dups = _dedup(a[:, 0], a, order, "status", "t_host_s")
    a = a[keep]
    return StatusColumns(a[:, 0].copy(), a[:, 1:3].copy(), a[:, 3].copy(), dups + dups0)


def tag_columns(records: Iterable[Any] | None) -> TagColumns:
    names = ("t_host_s", "t_device_s", "frame_index", "x_mm", "y_mm", "tag_id")
    rows = _read(records, "tags", names)
    t = np.empty(len(rows))
    td = np.empty(len(rows))
    fi = np.empty(len(rows), dtype=np.int64)
    tid = np.empty(len(rows), dtype=np.int64)
    pos = np.empty((len(rows), 2))
    for i, r in enumerate(rows):
        t[i] = _float(r[0], "tags", i, "t_host_s")
        td[i] = _float(r[1], "tags", i, "t_device_s", allow_nan=True)
        fi[i] = _int(r[2], "tags", i, "frame_index")
        pos[i, 0] = _float(r[3], "tags", i, "x_mm")
        pos[i, 1] = _float(r[4], "tags", i, "y_mm")
        tid[i] = _int(r[5], "tags", i, "tag_id")
    return _tags_from_arrays(t, td, fi, tid, pos)


def _tags_from_arrays(t: np.ndarray, td: np.ndarray, fi: np.ndarray, tid: np.ndarray,
                      pos: np.ndarray, dups0: int = 0) -> TagColumns:
    order = np.lexsort((tid, fi, t))
    t, td, fi, tid, pos = t[order], td[order], fi[order], tid[order], pos[order]
    key = np.stack([fi, tid], axis=1)
    payload = np.column_stack([t, td, fi, tid, pos])
    keep, dups = _dedup(key, payload, order, "tags", "frame_index and tag_id")
    # _dedup compares neighbours; keys are sorted by time first, so look for equal keys globally
    t, td, fi, tid, pos = t[keep], td[keep], fi[keep], tid[keep], pos[keep]
    if len(fi):
        uniq = np.unique(np.stack([fi, tid], axis=1), axis=0)
        if len(uniq) != len(fi):
            raise DataError("tags: one frame_index and tag_id appears at two host times")
        back = np.flatnonzero(np.diff(fi) < 0)
        if len(back):
            j = back[0] + 1
            raise DataError(
                f"tags: frame_index goes back from {fi[j - 1]} to {fi[j]} at host time "
                f"{t[j]:.6f} s: a camera clock jump or records from two runs"
            )
        ok = np.isfinite(td)
        if ok.sum() >= 2:
            dt = np.diff(td[ok])
            if np.any(dt < 0):
                raise DataError("tags: camera t_device_s goes backwards with host time")
    return TagColumns(t, td, fi, tid, pos, dups + dups0)


def tactile_columns(records: Iterable[Any] | None, clock_jump_s: float = 0.1) -> TactileColumns:
    rows = _read(records, "tactile", ("seq", "t_device_s", "t_host_s", "counts"),
                 {"crc_dropped": 0, "crc_ok": True})
    n = len(rows)
    seq = np.empty(n, dtype=np.int64)
    td = np.empty(n)
    th = np.empty(n)
    counts = np.empty((n, N_ELECTRODES), dtype=np.int64)
    crc_dropped = np.zeros(n, dtype=np.int64)
    crc_bad = np.zeros(n, dtype=bool)
    for i, r in enumerate(rows):
        seq[i] = _int(r[0], "tactile", i, "seq")
        td[i] = _float(r[1], "tactile", i, "t_device_s")
        th[i] = _float(r[2], "tactile", i, "t_host_s")
        c = np.asarray(r[3])
        if c.shape != (N_ELECTRODES,):
            raise DataError(f"tactile record {i}: counts has shape {c.shape}, expected (19,)")
        if not np.issubdtype(c.dtype, np.integer):
            if not (np.issubdtype(c.dtype, np.floating) and np.all(np.isfinite(c))
                    and np.all(c == np.round(c))):
                raise DataError(f"tactile record {i}: counts are not integers")
        if c.min() < 0 or c.max() > COUNTS_MAX:
            raise DataError(f"tactile record {i}: counts outside 0..{COUNTS_MAX}")
        counts[i] = c.astype(np.int64)
        crc_dropped[i] = int(r[4] or 0)
        crc_bad[i] = r[5] is False
    order = np.argsort(seq, kind="stable")
    seq, td, th, counts = seq[order], td[order], th[order], counts[order]
    crc_dropped, crc_bad = crc_dropped[order], crc_bad[order]
    payload = np.column_stack([seq, td, th, counts])
    keep, dups = _dedup(seq, payload, order, "tactile", "seq")
    seq, td, th, counts = seq[keep], td[keep], th[keep], counts[keep]
    crc_dropped, crc_bad = crc_dropped[keep], crc_bad[keep]
    if n and len(seq) >= 2:
        back = np.flatnonzero(np.diff(td) <= 0)
        if len(back):
            j = back[0] + 1
            raise DataError(
                f"tactile: device clock goes back at seq {seq[j]} ({td[j - 1]:.6f} -> "
                f"{td[j]:.6f} s): the device clock jumped or reset"
            )
        off = td - th
        step = np.abs(np.diff(off))
        # a late delivery raises host time for one frame; a jump shifts every later frame
        big = np.flatnonzero(step > clock_jump_s)
        for j in big:
            before = np.median(off[max(0, j - 20): j + 1])
            after = np.median(off[j + 1: j + 22])
            if abs(after - before) > clock_jump_s:
                raise DataError(
                    f"tactile: device clock jumps by {after - before:+.3f} s against host time "
                    f"at seq {seq[j + 1]} (host {th[j + 1]:.3f} s); split the run there"
                )
    return TactileColumns(seq, td, th, counts, crc_dropped, crc_bad, dups)


def merge_commands(a: CommandColumns, b: CommandColumns) -> CommandColumns:
    arr = np.concatenate([
        np.column_stack([a.t_host_s, a.t_due_s, a.pos_mm, a.feed_mm_min]),
        np.column_stack([b.t_host_s, b.t_due_s, b.pos_mm, b.feed_mm_min]),
    ]).reshape(-1, 5)
    return _commands_from_array(arr, a.duplicates + b.duplicates)


def merge_status(a: StatusColumns, b: StatusColumns) -> StatusColumns:
    arr = np.concatenate([np.column_stack([a.t_host_s, a.pos_mm, a.t_query_s]),
                          np.column_stack([b.t_host_s, b.pos_mm, b.t_query_s])]).reshape(-1, 4)
    return _status_from_array(arr, a.duplicates + b.duplicates)


def merge_tags(a: TagColumns, b: TagColumns) -> TagColumns:
    return _tags_from_arrays(
        np.concatenate([a.t_host_s, b.t_host_s]), np.concatenate([a.t_device_s, b.t_device_s]),
        np.concatenate([a.frame_index, b.frame_index]), np.concatenate([a.tag_id, b.tag_id]),
        np.concatenate([a.pos_mm, b.pos_mm]).reshape(-1, 2), a.duplicates + b.duplicates,
    )


def keep_after(cols: Any, t_min: float) -> Any:
    """The same columns without the records stamped before `t_min` (commands: by due time)."""
    import dataclasses

    t = cols.t_due_s if isinstance(cols, CommandColumns) else cols.t_host_s
    m = t >= t_min
    if m.all():
        return cols
    changes = {f.name: getattr(cols, f.name)[m] for f in dataclasses.fields(cols)
               if isinstance(getattr(cols, f.name), np.ndarray)}
    return dataclasses.replace(cols, **changes)


def span(t: np.ndarray) -> tuple[float, float]:
    return (float(t[0]), float(t[-1])) if len(t) else (math.nan, math.nan)


def check_overlap(named_times: dict[str, np.ndarray], slack_s: float = 5.0) -> None:
    """Raise DataError when the host times of two non-empty streams do not overlap (within
    `slack_s`): they were stamped by different clocks or come from different runs."""
    spans = {k: span(v) for k, v in named_times.items() if len(v)}
    names = list(spans)
    for i, a in enumerate(names):
        for b in names[i + 1:]:
            (a0, a1), (b0, b1) = spans[a], spans[b]
            if a0 > b1 + slack_s or b0 > a1 + slack_s:
                raise DataError(
                    f"{a} host times [{a0:.3f}, {a1:.3f}] s do not overlap {b} host times "
                    f"[{b0:.3f}, {b1:.3f}] s: different clocks or different runs"
                )
