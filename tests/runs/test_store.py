"""The run store through its API: round trips, bad input, refusals before a run starts, and every
state a crash can leave (built on disk as a crash leaves it)."""

from __future__ import annotations

import json
import os
import shutil
import struct
import subprocess
import sys
import tempfile
import tomllib
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from hapctl.config import from_mapping
from hapctl.errors import ConfigError, DataError, HapctlError
from hapctl.runs import RunStore, StoreSettings, load, read_raw
from tests.runs.conftest import CONFIG, episode_arrays, make_run, synthetic_scene, write_raw


def test_round_trip(tmp_path: Path, rng: np.random.Generator) -> None:
    scene, meta = synthetic_scene()
    store = RunStore.create(tmp_path / "run", CONFIG, scene, meta)
    saved = []
    for k in range(2):
        n_raw = write_raw(store, k, rng, seconds=1.0)
        arrays = episode_arrays(k, rng)
        saved.append((arrays, n_raw))
        store.save_episode(k, **arrays, grid_extent_mm=(0.0, 0.0, 145.0, 145.0))
    store.log("two episodes\nand a second line")
    store.write_summary({"test_mse": 0.5, "nan": float("nan")})
    store.close()

    run = load(tmp_path / "run")
    assert run.complete and run.problems == [] and run.partial_raw == []
    assert run.meta["strategy"] == "active" and run.meta["seed"] == 11 and run.meta["scene"] == "leaf"
    assert run.meta["format_version"] == 1 and "created_utc" in run.meta and "hapctl_version" in run.meta
    # None has no TOML form: left out; everything else as given
    assert run.config == {"run": CONFIG["run"], "model": {k: v for k, v in CONFIG["model"].items() if v is not None}}
    for name, arr in scene.items():
        np.testing.assert_array_equal(run.scene[name], arr)
        assert run.scene[name].dtype == arr.dtype
    assert run.scene_meta == meta
    assert run.summary == {"test_mse": 0.5, "nan": None}
    assert [ep.index for ep in run.episodes] == [0, 1]
    for ep, (arrays, n_raw) in zip(run.episodes, saved, strict=True):
        for key, value in arrays["plan"].items():
            np.testing.assert_array_equal(ep.plan[key], value)
        np.testing.assert_array_equal(ep.entropy, arrays["entropy"])
        np.testing.assert_array_equal(ep.target, arrays["target"])
        for key, value in arrays["samples"].items():
            np.testing.assert_array_equal(ep.samples[key], value)
            assert ep.samples[key].dtype == value.dtype
        assert ep.executed is not None
        np.testing.assert_array_equal(ep.executed["x_mm"], arrays["path"]["x_mm"])
        assert ep.checkpoint == arrays["checkpoint"]
        assert ep.alignment == {**arrays["alignment"], "drift_ppm": None}
        assert ep.metrics == {"episode": ep.index, **arrays["metrics"]}
        assert ep.grid_extent_mm == (0.0, 0.0, 145.0, 145.0)
        assert run.raw_info(ep.index).n_messages == n_raw
    assert run.metrics == [ep.metrics for ep in run.episodes]
    jsonl = [json.loads(line) for line in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    assert jsonl == run.metrics
    allx = run.samples()
    assert allx["x"].shape == (600, 57)
    np.testing.assert_array_equal(allx["episode"], np.repeat([0, 1], 300))
    assert "two episodes\n    and a second line" in run.log_text


def test_raw_columns_known_answer(tmp_path: Path, rng: np.random.Generator) -> None:
    make_run(tmp_path / "run", rng, 1)
    run = load(tmp_path / "run")
    raw = run.raw(0)
    assert set(raw) == {"/biotac/frame", "/gantry/command", "/gantry/status", "/camera/tag"}
    bio = raw["/biotac/frame"]
    assert bio["counts"].shape == (50, 19) and bio["counts"].dtype == np.int64
    np.testing.assert_array_equal(bio["seq"], np.arange(50))
    np.testing.assert_allclose(bio["t_host_s"], np.arange(50) / 100)
    np.testing.assert_array_equal(bio["log_time_ns"], np.round(np.arange(50) / 100 * 1e9).astype(np.int64))
    tag = raw["/camera/tag"]
    assert np.isnan(tag["t_device_s"][0]) and np.isfinite(tag["t_device_s"][1:]).all()  # NaN -> null -> NaN
    status = raw["/gantry/status"]
    assert list(status["state"]) == ["Jog"] * 5
    np.testing.assert_allclose(status["x_mm"], 50.0 + np.arange(0, 50, 10) * 0.9)
    only = run.raw(0, topics=["/gantry/command"])
    assert list(only) == ["/gantry/command"]


def test_mcap_package_reads_closed_file_and_schemas_validate(small_run: Path) -> None:
    from mcap.reader import make_reader

    run = load(small_run)
    path = run.raw_file(1)
    with path.open("rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        assert summary.statistics.message_count == run.raw_info(1).n_messages
        topics = {ch.topic: ch for ch in summary.channels.values()}
        assert all(ch.message_encoding == "json" for ch in topics.values())
        assert all(summary.schemas[ch.schema_id].encoding == "jsonschema" for ch in topics.values())
        messages = list(reader.iter_messages())
    import jsonschema

    for schema, _channel, message in messages:
        assert schema is not None
        jsonschema.validate(json.loads(message.data), json.loads(schema.data))
        assert message.log_time == message.publish_time


def _record_ends(data: bytes) -> list[int]:
    """Offsets where MCAP records end (8-byte magic, then opcode u8 + length u64 + body)."""
    ends, pos = [8], 8
    while pos + 9 <= len(data):
        pos += 9 + struct.unpack_from("<Q", data, pos + 1)[0]
        ends.append(pos)
    return ends


@pytest.mark.parametrize("every", [False, pytest.param(True, marks=pytest.mark.slow)])
def test_truncated_file_reads_a_prefix_at_every_cut(tmp_path: Path, rng: np.random.Generator, every: bool) -> None:
    """Cut a file at byte offsets (fast: around every record boundary and 150 random offsets;
    slow: every offset): the reader returns a prefix of the messages and never fails."""
    from hapctl.runs import RawWriter

    path = tmp_path / "e.mcap"
    with RawWriter(path) as raw:
        for i in range(12):
            raw.write("/biotac/frame", i * 0.01, {"seq": i, "t_device_s": 0.0, "counts": rng.integers(0, 4096, 19)})
            raw.write("/gantry/status", i * 0.01, {"state": "Idle", "x_mm": i, "y_mm": 0.0, "z_mm": 0.0, "feed_mm_min": 0.0})
    data = path.read_bytes()
    full, info = read_raw(path)
    assert info.closed and not info.truncated and info.n_messages == 24
    last = -1
    cut = tmp_path / "cut.mcap"
    if every:
        offsets = list(range(len(data) + 1))
    else:
        near = {e + d for e in _record_ends(data) for d in (-2, -1, 0, 1, 2)}
        offsets = sorted({n for n in near if 0 <= n <= len(data)} | set(rng.integers(0, len(data), 150).tolist()))
    for n in offsets:
        cut.write_bytes(data[:n])
        cols, cinfo = read_raw(cut)
        seq = cols.get("/biotac/frame", {}).get("seq", np.zeros(0, np.int64))
        np.testing.assert_array_equal(seq, full["/biotac/frame"]["seq"][: len(seq)])
        assert cinfo.n_messages >= last
        last = cinfo.n_messages
        assert cinfo.closed == (n == len(data))
        if n < len(data):
            assert cinfo.truncated == (n != cinfo.bytes_read)


def test_open_file_is_readable_and_flushed_without_being_asked(tmp_path: Path) -> None:
    from hapctl.runs import RawWriter

    raw = RawWriter(tmp_path / "e.mcap", flush_interval_s=0.3, fsync_interval_s=0.6)
    try:
        for i in range(5):
            raw.write("/gantry/status", 0.001 * i, {"state": "Jog", "x_mm": i, "y_mm": 0.0, "z_mm": 0.0, "feed_mm_min": 0.0})
        assert read_raw(tmp_path / "e.mcap")[1].n_messages == 0  # still in the writer's buffer
        deadline = 50
        while read_raw(tmp_path / "e.mcap")[1].n_messages < 5 and deadline:
            import time

            time.sleep(0.05)
            deadline -= 1
        cols, info = read_raw(tmp_path / "e.mcap")
        assert info.n_messages == 5 and not info.closed  # the background thread handed it to the OS
        np.testing.assert_array_equal(cols["/gantry/status"]["x_mm"], np.arange(5.0))
        # data time counts as well: a lockstep simulation is faster than the wall clock
        for i in range(5, 40):
            raw.write("/gantry/status", 0.1 * i, {"state": "Jog", "x_mm": i, "y_mm": 0.0, "z_mm": 0.0, "feed_mm_min": 0.0})
        assert read_raw(tmp_path / "e.mcap")[1].n_messages >= 37
    finally:
        raw.close()
    assert read_raw(tmp_path / "e.mcap")[1].closed


def test_camera_frames_at_reduced_rate_round_trip(tmp_path: Path) -> None:
    from hapctl.runs import RawWriter

    with RawWriter(tmp_path / "e.mcap", frame_interval_s=0.5) as raw:
        kept = [raw.write_frame(i / 30, bytes([i, 255, 0]), frame_index=i, fmt="png") for i in range(60)]
        img = np.zeros((8, 8, 3), np.uint8)
        img[2:5, 3] = 200
        assert raw.write_frame(10.0, img, frame_index=300, fmt="png")
    assert sum(kept) == 4  # t = 0, 0.5, 1.0, 1.5 s
    cols, _ = read_raw(tmp_path / "e.mcap")
    frames = cols["/camera/frame"]
    assert list(frames["frame_index"]) == [0, 15, 30, 45, 300]
    assert frames["data"][1] == bytes([15, 255, 0])
    assert list(frames["timestamp.sec"]) == [0, 0, 1, 1, 10] and frames["timestamp.nsec"][1] == 500_000_000
    import cv2

    decoded = cv2.imdecode(np.frombuffer(frames["data"][4], np.uint8), cv2.IMREAD_UNCHANGED)
    np.testing.assert_array_equal(decoded, img)


@pytest.mark.parametrize(
    ("topic", "t", "record", "match"),
    [
        ("biotac", 0.0, {"seq": 0}, "starting with '/'"),
        ("/x", -1.0, {"a": 1.0}, "finite and >= 0"),
        ("/x", float("nan"), {"a": 1.0}, "finite and >= 0"),
        ("/x", 0.0, {"a": object()}, "cannot store a object"),
        ("/x", 0.0, [1, 2], "must be a dict"),
        ("/x", 0.0, {"a": 1.0, "t_host_s": 5.0}, "differs from the write time"),
        ("/gantry/status", 0.0, {"state": "Jog", "x_mm": 1.0}, "lacks field"),
        ("/x", 0.0, {"a": np.array(["s"])}, "must be numeric"),
    ],
)
def test_raw_write_rejects_bad_records(tmp_path: Path, topic, t, record, match) -> None:
    from hapctl.runs import RawWriter

    with RawWriter(tmp_path / "e.mcap") as raw, pytest.raises(DataError, match=match):
        raw.write(topic, t, record)


def test_raw_write_keeps_fields_and_kinds_per_topic(tmp_path: Path) -> None:
    from hapctl.runs import RawWriter

    with RawWriter(tmp_path / "e.mcap") as raw:
        raw.write("/x", 0.0, {"a": 1.0, "s": "on"})
        raw.write("/x", 0.1, {"s": "off", "a": float("nan")})  # order free, NaN allowed for numbers
        with pytest.raises(DataError, match="differ from the topic's fields"):
            raw.write("/x", 0.2, {"a": 1.0})
        with pytest.raises(DataError, match=r"/x\.a: expected a num"):
            raw.write("/x", 0.2, {"a": "1.0", "s": "on"})
    with pytest.raises(DataError, match="closed"):
        raw.write("/x", 0.3, {"a": 1.0, "s": "on"})
    cols, info = read_raw(tmp_path / "e.mcap")
    assert info.n_messages == 2 and list(cols["/x"]["s"]) == ["on", "off"]
    assert cols["/x"]["a"][0] == 1.0 and np.isnan(cols["/x"]["a"][1])


def test_save_episode_rejects_bad_input(tmp_path: Path, rng: np.random.Generator) -> None:
    scene, meta = synthetic_scene()
    with RunStore.create(tmp_path / "run", CONFIG, scene, meta) as store:
        good = episode_arrays(0, rng)
        with pytest.raises(DataError, match="next episode to save is 0"):
            store.save_episode(1, **good)
        cases: list[tuple[dict[str, Any], str]] = [
            ({"plan": {"t_s": np.arange(3.0), "x_mm": np.arange(3.0)}}, "plan: missing 'y_mm'"),
            ({"plan": {"t_s": np.arange(3.0), "x_mm": np.arange(4.0), "y_mm": np.arange(3.0)}}, "plan.x_mm: shape"),
            ({"entropy": np.full((4, 4), np.nan)}, "entropy: contains NaN"),
            ({"entropy": np.zeros(5)}, "entropy: expected 2-D"),
            ({"samples": {**good["samples"], "c": np.zeros((300, 3))}}, r"samples.c: expected shape \(300, 2\)"),
            ({"samples": {**good["samples"], "flags": np.zeros(5)}}, "samples.flags: expected 300 rows"),
            ({"checkpoint": "not bytes"}, "checkpoint: expected bytes"),
            ({"metrics": {**good["metrics"], "episode": 3}}, "metrics.episode is 3"),
            ({"metrics": {"when": object()}}, "cannot store a object"),
        ]
        for change, match in cases:
            with pytest.raises(DataError, match=match):
                store.save_episode(0, **{**good, **change})
        assert store.last_complete_episode == -1
        store.save_episode(0, **good)
        with pytest.raises(DataError, match="complete already"):
            store.raw_writer(0)
        writer = store.raw_writer(1)
        with pytest.raises(DataError, match="open already"):
            store.raw_writer(1)
        writer.close()
    run = load(tmp_path / "run")
    assert len(run.episodes) == 1 and not run.complete


def test_create_refuses_to_clobber(tmp_path: Path, rng: np.random.Generator) -> None:
    scene, meta = synthetic_scene()
    make_run(tmp_path / "run", rng, 1, raw=False)
    with pytest.raises(ConfigError, match="exists"):
        RunStore.create(tmp_path / "run", CONFIG, scene, meta)
    RunStore.create(tmp_path / "run", CONFIG, scene, meta, overwrite=True).close()
    assert load(tmp_path / "run").episodes == []
    other = tmp_path / "home"
    other.mkdir()
    (other / "thesis.tex").write_text("precious")
    with pytest.raises(ConfigError, match="not a run directory: refusing"):
        RunStore.create(other, CONFIG, scene, meta, overwrite=True)
    assert (other / "thesis.tex").read_text() == "precious"
    empty = tmp_path / "empty"
    empty.mkdir()
    RunStore.create(empty, CONFIG, scene, meta).close()  # an existing empty directory is fine
    assert load(empty).meta["seed"] == 11
    with pytest.raises(DataError, match="reserved"):
        RunStore.create(tmp_path / "r2", {"hapctl_run": {}}, scene, meta)
    with pytest.raises(DataError, match="cannot write a"):
        RunStore.create(tmp_path / "r3", {"a": {"b": object()}}, scene, meta)
    with pytest.raises(DataError, match="scene: bad array name"):
        RunStore.create(tmp_path / "r4", CONFIG, {"../x": np.zeros(2)}, meta)
    assert not (tmp_path / "r2").exists() and not (tmp_path / "r4").exists()


def test_one_writer_per_run(tmp_path: Path, rng: np.random.Generator) -> None:
    scene, meta = synthetic_scene()
    store = RunStore.create(tmp_path / "run", CONFIG, scene, meta)
    with pytest.raises(ConfigError, match="in use by another process"):
        RunStore.resume(tmp_path / "run")
    with pytest.raises(ConfigError, match="in use by another process"):
        RunStore.create(tmp_path / "run", CONFIG, scene, meta, overwrite=True)
    store.close()
    store, last = RunStore.resume(tmp_path / "run")
    assert last == -1
    store.close()


def test_not_enough_free_space_is_refused_before_writing(tmp_path: Path) -> None:
    scene, meta = synthetic_scene()
    free_mb = shutil.disk_usage(tmp_path).free / 1e6
    settings = StoreSettings(min_free_mb=free_mb + 1e6)
    with pytest.raises(ConfigError, match=r"MB free on its disk, the run store needs at least .* \(store.min_free_mb\)"):
        RunStore.create(tmp_path / "runs" / "r", CONFIG, scene, meta, settings=settings)
    assert not (tmp_path / "runs").exists()
    RunStore.create(tmp_path / "r", CONFIG, scene, meta).close()
    with pytest.raises(ConfigError, match=r"store\.min_free_mb"):
        RunStore.resume(tmp_path / "r", settings=settings)


_CREATE_IN = """
import sys, numpy as np
from hapctl.errors import HapctlError
from hapctl.runs import RunStore
try:
    RunStore.create(sys.argv[1], {"run": {"seed": 1}}, {"h": np.zeros(3)}, {})
except HapctlError as exc:
    print(type(exc).__name__, exc)
    sys.exit(2)
"""


@pytest.fixture
def public_tmp() -> Iterator[Path]:
    """A temporary directory that other users can traverse (pytest's tmp_path is private)."""
    d = Path(tempfile.mkdtemp(prefix="hapctl-ro-"))
    d.chmod(0o755)
    yield d
    for p in d.rglob("*"):
        p.chmod(0o755) if p.is_dir() else None
    shutil.rmtree(d)


def _as_unprivileged(cmd: list[str]) -> list[str]:
    if os.geteuid() != 0:
        return cmd
    setpriv = shutil.which("setpriv")
    if setpriv is None:
        pytest.skip("running as root without setpriv: cannot make a directory read-only")
    wrapped = [setpriv, "--reuid=65534", "--regid=65534", "--clear-groups"]
    probe = subprocess.run([*wrapped, sys.executable, "-c", "import hapctl.runs"], capture_output=True, cwd="/", timeout=60)
    if probe.returncode != 0:
        pytest.skip("the unprivileged user cannot import hapctl from this checkout (private parent directory)")
    return [*wrapped, *cmd]


def test_read_only_directory_is_refused(public_tmp: Path) -> None:
    """A real read-only directory: as root (who ignores permission bits) the attempt runs in a
    process of the unprivileged user nobody."""
    ro = public_tmp / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    for target in (ro / "run", ro / "deeper" / "run"):
        cmd = _as_unprivileged([sys.executable, "-c", _CREATE_IN, str(target)])
        out = subprocess.run(cmd, capture_output=True, text=True, cwd="/", timeout=60)
        assert out.returncode == 2, out.stderr
        assert out.stdout.startswith("ConfigError run directory parent") and "is not writable" in out.stdout
    assert list(ro.iterdir()) == []
    hidden = public_tmp / "hidden"
    hidden.mkdir()
    hidden.chmod(0o700)  # not even searchable by the user
    cmd = _as_unprivileged([sys.executable, "-c", _CREATE_IN, str(hidden / "run")])
    out = subprocess.run(cmd, capture_output=True, text=True, cwd="/", timeout=60)
    assert out.returncode == 2, out.stderr
    assert out.stdout.startswith("ConfigError") and ("not accessible" in out.stdout or "not writable" in out.stdout)


def test_store_settings_validate_and_load_from_a_table() -> None:
    s = from_mapping(StoreSettings, {"flush_interval_s": 0.25, "min_free_mb": 10}, "store")
    assert s == StoreSettings(flush_interval_s=0.25, min_free_mb=10.0)
    with pytest.raises(ConfigError, match=r"store.flush_interval_s: must be at most 1 s"):
        StoreSettings(flush_interval_s=2.0)
    with pytest.raises(ConfigError, match=r"store\.min_free_mb"):
        StoreSettings(min_free_mb=-1.0)
    with pytest.raises(ConfigError, match=r"unknown config field .store\.fsync."):
        from_mapping(StoreSettings, {"fsync": True}, "store")


# -- what a crash leaves, built as a crash leaves it ------------------------------------------------


def test_half_written_episode_is_ignored_and_discarded_on_resume(tmp_path: Path, rng: np.random.Generator) -> None:
    run_dir = make_run(tmp_path / "run", rng, 2, summary=False)
    # killed while saving episode 2: its temporary directory holds some files, no DONE
    tmp = run_dir / "episodes" / ".tmp-002-4242"
    tmp.mkdir()
    (tmp / "plan.npz").write_bytes(b"PK\x03\x04 half")
    # ... and its raw file was being written, never closed
    raw = run_dir / "raw" / "episode_002.mcap"
    shutil.copy(run_dir / "raw" / "episode_001.mcap", raw)
    data = raw.read_bytes()
    raw.write_bytes(data[: len(data) * 2 // 3])
    run = load(run_dir)
    assert [ep.index for ep in run.episodes] == [0, 1] and not run.complete
    assert any(".tmp-002" in p for p in run.problems)
    assert raw in run.partial_raw
    store, last = RunStore.resume(run_dir)
    assert last == 1
    assert not tmp.exists() and not raw.exists()
    partial = run_dir / "raw" / "episode_002.partial.mcap"
    assert partial.is_file() and partial.read_bytes() == data[: len(data) * 2 // 3]
    write_raw(store, 2, rng, seconds=0.2)
    store.save_episode(2, **episode_arrays(2, rng))
    store.write_summary({})
    store.close()
    run = load(run_dir)
    assert [ep.index for ep in run.episodes] == [0, 1, 2] and run.complete and run.problems == []
    assert run.raw_info(2).closed and run.raw_file(2).name == "episode_002.mcap"
    assert "discarded half-written .tmp-002-4242" in run.log_text
    # a second crash in episode 2's place keeps both partial files
    store, last = RunStore.resume(run_dir)
    assert last == 2
    store.close()


def test_episode_without_manifest_or_with_a_short_file_is_not_complete(tmp_path: Path, rng: np.random.Generator) -> None:
    run_dir = make_run(tmp_path / "run", rng, 3, raw=False)
    with (run_dir / "episodes" / "001" / "model.pt").open("r+b") as fh:
        fh.truncate(100)  # a file that did not reach the disk whole
    run = load(run_dir)
    assert [ep.index for ep in run.episodes] == [0]
    assert any("001: model.pt is missing or has the wrong size" in p for p in run.problems)
    assert any("002: follows an incomplete episode" in p for p in run.problems)
    (run_dir / "episodes" / "000" / "DONE").unlink()
    assert load(run_dir).episodes == []
    store, last = RunStore.resume(run_dir)
    assert last == -1 and list((run_dir / "episodes").iterdir()) == []
    assert (run_dir / "metrics.jsonl").read_text() == ""
    store.close()


def test_metrics_jsonl_is_repaired_from_the_episodes(tmp_path: Path, rng: np.random.Generator) -> None:
    run_dir = make_run(tmp_path / "run", rng, 3, raw=False, summary=False)
    jsonl = run_dir / "metrics.jsonl"
    lines = jsonl.read_text().splitlines(keepends=True)
    jsonl.write_text(lines[0] + lines[1][:10])  # killed after the rename, while appending
    run = load(run_dir)
    assert [m["episode"] for m in run.metrics] == [0, 1, 2]  # from episodes/NNN/metrics.json
    store, last = RunStore.resume(run_dir)
    store.close()
    assert last == 2 and jsonl.read_text() == "".join(lines)


def test_resume_reopens_a_finished_run(tmp_path: Path, rng: np.random.Generator) -> None:
    run_dir = make_run(tmp_path / "run", rng, 1, raw=False)
    assert load(run_dir).complete
    store, last = RunStore.resume(run_dir)
    assert last == 0 and not load(run_dir).complete
    assert json.loads((run_dir / "summary.previous.json").read_text())["episodes"] == 1
    store.close()


def test_interrupted_create_leaves_no_run_and_is_cleaned_up(tmp_path: Path, rng: np.random.Generator) -> None:
    scene, meta = synthetic_scene()
    stale = tmp_path / ".run.creating-99999"
    (stale / "scene").mkdir(parents=True)
    assert not (tmp_path / "run").exists()
    with pytest.raises(DataError, match="run directory not found"):
        load(tmp_path / "run")
    RunStore.create(tmp_path / "run", CONFIG, scene, meta).close()
    assert not stale.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]
    # killed while an overwrite deleted the old run: it had been renamed out of the way first
    make_run(tmp_path / "old", rng, 1, raw=False)
    os.rename(tmp_path / "old", tmp_path / ".run.replaced-4242")
    RunStore.create(tmp_path / "run", CONFIG, scene, meta, overwrite=True).close()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]


def test_resume_removes_leftovers_of_atomic_writes(tmp_path: Path, rng: np.random.Generator) -> None:
    run_dir = make_run(tmp_path / "run", rng, 1, raw=False)
    (run_dir / ".summary.json.abc123.tmp").write_text("{half")
    (run_dir / ".metrics.jsonl.xyz.tmp").write_text("")
    store, _ = RunStore.resume(run_dir)
    store.close()
    assert not list(run_dir.glob(".*.tmp"))


def test_load_rejects_what_is_not_a_run(tmp_path: Path) -> None:
    with pytest.raises(DataError, match=r"no run\.toml"):
        load(tmp_path)
    (tmp_path / "run.toml").write_text("this is = = not toml")
    with pytest.raises(DataError, match="unreadable"):
        load(tmp_path)
    with pytest.raises(ConfigError, match="not a run directory"):
        RunStore.resume(tmp_path / "nothing")


def test_run_toml_is_plain_toml(small_run: Path) -> None:
    data = tomllib.loads((small_run / "run.toml").read_text())
    assert data["hapctl_run"]["strategy"] == "active"
    assert data["model"]["widths"] == [300, 240]


def test_errors_are_hapctl_errors() -> None:
    from hapctl.runs import StoreWriteError

    assert issubclass(StoreWriteError, HapctlError) and issubclass(StoreWriteError, OSError)


def test_documented_reader_without_hapctl_agrees_on_cut_files(tmp_path: Path, rng: np.random.Generator) -> None:
    """docs/run-format.md's recipe for a file that was not closed (the mcap package's
    StreamReader, stopping at the cut) reads the same messages as read_raw, at many cuts."""
    import io

    from mcap.exceptions import EndOfFile
    from mcap.records import Message
    from mcap.stream_reader import StreamReader

    from hapctl.runs import RawWriter

    path = tmp_path / "e.mcap"
    with RawWriter(path) as raw:
        for i in range(30):
            raw.write("/biotac/frame", i * 0.01, {"seq": i, "t_device_s": 0.0, "counts": rng.integers(0, 4096, 19)})
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    near = {e + d for e in _record_ends(data) for d in (-9, -1, 0, 1, 4)}
    for n in sorted({n for n in near if 8 <= n < len(data)} | set(rng.integers(8, len(data), 60).tolist())):
        theirs = []
        try:
            for record in StreamReader(io.BytesIO(data[:n])).records:
                if isinstance(record, Message):
                    theirs.append(json.loads(record.data)["seq"])
        except (EndOfFile, struct.error):
            pass
        cut.write_bytes(data[:n])
        cols, _ = read_raw(cut)
        ours = cols.get("/biotac/frame", {}).get("seq", np.zeros(0, np.int64)).tolist()
        assert theirs == ours, n


_WRITE_UNTIL_FULL = """
import resource, signal, sys
import numpy as np
from hapctl.runs import RunStore, StoreWriteError
signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
resource.setrlimit(resource.RLIMIT_FSIZE, (200_000, 200_000))  # writes past 200 kB fail (EFBIG)
store = RunStore.create(sys.argv[1], {"run": {"seed": 1}}, {}, {})
raw = store.raw_writer(0)
try:
    for i in range(100_000):
        raw.write("/biotac/frame", i * 0.01, {"seq": i, "t_device_s": 0.0, "counts": list(range(19))})
    print("no error")
except StoreWriteError as exc:
    print("raw", i, exc)
try:
    store.save_episode(0, plan={"t_s": [0.0], "x_mm": [0.0], "y_mm": [0.0]}, target=None, entropy=None,
                       samples={"x": np.zeros((1, 57)), "c": np.zeros((1, 2)), "t_host_s": [0.0]},
                       checkpoint=b"", alignment={}, metrics={})
    print("no error")
except StoreWriteError as exc:
    print("save-raw", exc)  # the episode's raw data cannot be made durable: no complete episode
store2 = RunStore.create(sys.argv[1] + "2", {"run": {"seed": 1}}, {}, {})
try:
    store2.save_episode(0, plan={"t_s": [0.0], "x_mm": [0.0], "y_mm": [0.0]}, target=None, entropy=None,
                       samples={"x": np.zeros((1, 57)), "c": np.zeros((1, 2)), "t_host_s": [0.0]},
                       checkpoint=bytes(300_000), alignment={}, metrics={})
    print("no error")
except StoreWriteError as exc:
    print("save", exc)
"""


def test_a_failing_disk_during_a_run_is_a_store_write_error(tmp_path: Path) -> None:
    """A real write failure (a file-size limit makes write(2) fail) surfaces as StoreWriteError,
    and the run still loads with what reached the disk."""
    out = subprocess.run([sys.executable, "-c", _WRITE_UNTIL_FULL, str(tmp_path / "run")], capture_output=True, text=True, timeout=120)
    lines = out.stdout.splitlines()
    assert lines[0].startswith("raw ") and "episode_000.mcap" in lines[0], out.stdout + out.stderr
    assert lines[1].startswith("save-raw ") and "episode_000.mcap" in lines[1], out.stdout + out.stderr
    assert lines[2].startswith("save saving episode 0"), out.stdout + out.stderr
    for name in ("run", "run2"):
        run = load(tmp_path / name)
        assert run.episodes == [] and not list((tmp_path / name / "episodes").iterdir())
    cols, info = read_raw(tmp_path / "run" / "raw" / "episode_000.mcap")
    n = len(cols["/biotac/frame"]["seq"])
    assert n > 500 and info.bytes_read <= 200_000
    np.testing.assert_array_equal(cols["/biotac/frame"]["seq"], np.arange(n))
