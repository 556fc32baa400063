"""The closed loop on the rig drivers: the physical gantry, or the virtual rig of `hapctl sim serve`.

The same `Explorer` as in simulation drives a `RigPlant` (rig.grbl.Grbl, rig.biotac.BiotacReader,
rig.apriltag.TagTracker over a rig.camera.Camera with the calibration of `hapctl rig calibrate`).

    rig_cfg, cfg = load_rig_run_config("rig.toml")      # [rig] plus [loop] [model] [align] [planner]
    summary = run_on_rig(rig_cfg, cfg, "runs/bench-01")

What differs from `run_sim`: there is no ground truth (no feature mask, no salience) and no
simulated test set (`features=None`, `testset=None`); plans end at rest (the GRBL driver follows
one path at a time, from rest); the workspace is the driver's (the token inside the machine's
travel, or the `[rig] workspace_mm` override, which the driver refuses if it leaves the travel);
speed and acceleration limits are the machine's `$110/$111`, `$120/$121`.

Faults: a device that cannot be opened is a `DeviceOpenError` (a ConfigError naming the device
and its port; whatever was already open is closed, gantry first). A fault of any driver during
the run stops the machine (jog cancel, then the drivers close, gantry first), keeps every
complete episode in the run store (`--resume` continues from the last one) and is raised as one
`RigFault` naming the device.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Literal

from hapctl.config import check, from_mapping, load_toml, to_mapping
from hapctl.errors import ConfigError, HapctlError

OnAlarm = Literal["refuse", "unlock", "home"]


class DeviceOpenError(ConfigError):
    """A rig device cannot be opened or is not ready (names the device and its port)."""


class RigFault(HapctlError, RuntimeError):
    """A driver faulted during a run: the machine was stopped and the complete episodes kept."""

    def __init__(self, device: str, exc: BaseException, message: str) -> None:
        self.device = device
        self.cause = exc
        super().__init__(message)


@dataclass(frozen=True)
class RigConfig:
    """The `[rig]` table: where the devices are and how to drive them."""

    gantry_port: str
    """GRBL serial port: a path (/dev/ttyACM0) or a pyserial URL (socket://host:port)."""
    biotac_port: str
    """BioTac bridge serial port (docs/biotac-bridge.md)."""
    camera: str | int
    """Camera source: a device index (0), /dev/videoN, a video file, or tcp://HOST:PORT."""
    calibration: str
    """Camera-to-gantry calibration file written by `hapctl rig calibrate` (relative to the
    TOML file's directory)."""
    tag_id: int | None = None
    """Carriage tag id (tag36h11); None: the calibration's tag."""
    workspace_mm: tuple[float, float, float, float] | None = None
    """Override of the reachable rectangle x0, y0, x1, y1 (scene/work frame, mm); None: the
    145 mm token inside the machine's travel. Must lie inside the travel."""
    envelope_mm: tuple[float, float, float, float] | None = None
    """Override of the soft-limit box in machine coordinates (mm); None: from $130/$131, $I."""
    gantry_baudrate: int = 115200
    biotac_baudrate: int = 1_000_000
    on_alarm: OnAlarm = "refuse"
    """The port open resets GRBL and loses its position (Alarm with homing enabled): refuse,
    home ($H, needs $22=1) or, on a machine without homing, unlock ($X if in Alarm, then accept
    the reported position)."""
    safe_feed_mm_min: float = 1500.0
    """Feed of the move into the workspace when the machine starts outside it (mm/min)."""
    host_watchdog_s: float | None = 5.0
    """Cancel motion when the loop has not called the gantry driver for this long while it
    moves (s); None: off."""
    stream_watchdog_s: float | None = None
    """The GRBL driver stops the machine when the jog stream falls this far behind its plan
    (s); None: the driver's default (0.5 s)."""
    status_timeout_s: float | None = None
    """No GRBL status report for this long is a fault (s); None: the driver's default (0.6 s)."""
    biotac_stale_s: float = 0.5
    """No BioTac frame for this long is a fault (s)."""
    camera_stale_s: float = 1.0
    """No camera frame for this long is a fault (s)."""
    plan_speed_fraction: float = 1.0
    """Plans use this share of the machine's speed limit ($110/$111)."""
    plan_accel_fraction: float = 1.0
    """Plans use this share of the machine's acceleration limit ($120/$121). The driver keeps
    GRBL on the plan's clock at the full limits (docs/deploy.md); a lower share leaves margin."""
    scene: str = "rig"
    """A name for what lies on the bed (recorded in the run and its report)."""
    gantry_process: bool = True
    """Run the GRBL driver in its own process (rig.grbl.process), where the training cannot
    starve its threads; False: threads in this process."""
    require_soft_limits: bool = True
    """Refuse a machine with soft limits off ($20=0); `hapctl rig run --allow-no-soft-limits`
    clears it."""

    def __post_init__(self) -> None:
        for name in ("gantry_port", "biotac_port", "calibration"):
            check(isinstance(getattr(self, name), str) and getattr(self, name).strip() != "",
                  f"rig.{name}", "must be a non-empty string")
        check(not (isinstance(self.camera, str) and not self.camera.strip()), "rig.camera",
              "must be a device index, a path or a tcp:// URL")
        check(not isinstance(self.camera, bool) and not (isinstance(self.camera, int) and self.camera < 0),
              "rig.camera", "a device index must be >= 0")
        for name in ("workspace_mm", "envelope_mm"):
            box = getattr(self, name)
            if box is not None:
                check(len(box) == 4 and all(math.isfinite(v) for v in box), f"rig.{name}",
                      "must be four finite numbers x0, y0, x1, y1")
                check(box[2] > box[0] and box[3] > box[1], f"rig.{name}", f"is empty: {list(box)}")
        check(self.tag_id is None or 0 <= self.tag_id <= 586, "rig.tag_id",
              "must be a tag36h11 id, 0..586")
        check(self.gantry_baudrate > 0, "rig.gantry_baudrate", "must be positive")
        check(self.biotac_baudrate > 0, "rig.biotac_baudrate", "must be positive")
        check(self.on_alarm in ("refuse", "unlock", "home"), "rig.on_alarm",
              "must be 'refuse', 'unlock' or 'home'")
        check(math.isfinite(self.safe_feed_mm_min) and self.safe_feed_mm_min > 0,
              "rig.safe_feed_mm_min", "must be positive")
        check(self.host_watchdog_s is None or self.host_watchdog_s > 0, "rig.host_watchdog_s",
              "must be positive (or left out: off)")
        for name in ("plan_speed_fraction", "plan_accel_fraction"):
            v = getattr(self, name)
            check(math.isfinite(v) and 0 < v <= 1, f"rig.{name}", "must be in (0, 1]")
        for name in ("stream_watchdog_s", "status_timeout_s"):
            v = getattr(self, name)
            check(v is None or (math.isfinite(v) and v > 0), f"rig.{name}",
                  "must be positive (or left out: the driver's default)")
        check(self.biotac_stale_s > 0, "rig.biotac_stale_s", "must be positive")
        check(self.camera_stale_s > 0, "rig.camera_stale_s", "must be positive")

    @property
    def camera_source(self) -> str:
        return str(self.camera)


REQUIRED = {
    "gantry_port": "the GRBL serial port",
    "biotac_port": "the BioTac bridge's serial port",
    "camera": "the camera source",
    "calibration": "the calibration file from `hapctl rig calibrate`",
}


def rig_config_from_mapping(table: Any, base_dir: str | Path | None = None) -> RigConfig:
    """The `[rig]` table as a RigConfig; a relative calibration path is taken from `base_dir`."""
    if not isinstance(table, dict):
        raise ConfigError("[rig] must be a table")
    missing = [k for k in REQUIRED if k not in table]
    if missing:
        k = missing[0]
        raise ConfigError(f"[rig] lacks the field {k!r} ({REQUIRED[k]})")
    cfg = from_mapping(RigConfig, table, "rig")
    cal = Path(cfg.calibration).expanduser()
    if base_dir is not None and not cal.is_absolute():
        cal = Path(base_dir) / cal
    return replace(cfg, calibration=str(cal))


def load_rig_run_config(path: str | Path, **loop_overrides: Any) -> tuple[RigConfig, Any]:
    """`[rig]` and the run's other tables from one TOML file, `[loop]` fields overridden."""
    from hapctl.loop.run import run_config_from_mapping, with_loop_overrides

    p = Path(path)
    data = load_toml(p)
    if "rig" not in data:
        raise ConfigError(f"{p}: no [rig] table (needs {', '.join(REQUIRED)})")
    rig = rig_config_from_mapping(data.pop("rig"), base_dir=p.parent)
    return rig, with_loop_overrides(run_config_from_mapping(data), **loop_overrides)


# -- the devices ----------------------------------------------------------------------------


class TrackedCamera:
    """The carriage tag tracked on a camera's frames (a PoseSource) that owns its camera:
    `close()` stops the tracker, then the camera; `fault` is the camera's or the tracker's."""

    def __init__(self, camera: Any, tracker: Any) -> None:
        self.camera = camera
        self.tracker = tracker

    def drain(self) -> list[Any]:
        return self.tracker.drain()

    @property
    def fault(self) -> BaseException | None:
        return getattr(self.camera, "fault", None) or getattr(self.tracker, "_fault", None)

    @property
    def tag_id(self) -> int:
        return int(self.tracker.tag_id)

    def close(self) -> None:
        try:
            self.tracker.close()
        finally:
            self.camera.close()


def _close_quietly(dev: Any) -> None:
    try:
        dev.close()
    except Exception:  # best effort: the device may be the one that failed
        pass


def stop_gantry(gantry: Any) -> None:
    """Cancel motion (jog cancel, twice, as the driver does), best effort."""
    try:
        gantry.stop()
    except Exception:  # a faulted or vanished link: the driver stopped what it could
        pass


def _grbl_config(rig_cfg: RigConfig) -> Any:
    from rig.grbl import GrblConfig, GrblConfigError

    extra = {name: getattr(rig_cfg, name) for name in ("stream_watchdog_s", "status_timeout_s")
             if getattr(rig_cfg, name) is not None}
    try:
        return GrblConfig(workspace_mm=rig_cfg.workspace_mm, envelope_mm=rig_cfg.envelope_mm,
                          safe_feed_mm_min=rig_cfg.safe_feed_mm_min,
                          host_watchdog_s=rig_cfg.host_watchdog_s, **extra)
    except GrblConfigError as exc:
        raise ConfigError(f"[rig] {exc}") from None


def _tracking_summary(history: list[Any]) -> dict[str, Any]:
    """The executed-versus-planned error over this session's paths: RMS (weighted by reports)
    after each path's best constant delay, and the median delay."""
    stats = [h for h in history if h.n_reports > 0 and math.isfinite(h.rms_at_lag_mm)]
    if not stats:
        return {"tracking_rms_mm": None, "delay_s": None}
    n = sum(h.n_reports for h in stats)
    rms = math.sqrt(sum(h.n_reports * h.rms_at_lag_mm**2 for h in stats) / n)
    lags = sorted(h.lag_s for h in stats)
    return {"tracking_rms_mm": rms, "delay_s": lags[len(lags) // 2],
            "tracking_rms_mm_by_path": [h.rms_at_lag_mm for h in stats]}


def _open_gantry(rig_cfg: RigConfig) -> Any:
    from rig.grbl import Grbl, GrblConfigError
    from rig.grbl.process import GrblProcess

    port = rig_cfg.gantry_port
    opener: Any = GrblProcess.open if rig_cfg.gantry_process else Grbl.open
    try:
        g = opener(port, _grbl_config(rig_cfg), baudrate=rig_cfg.gantry_baudrate)
    except GrblConfigError as exc:  # e.g. the workspace override outside the travel
        raise DeviceOpenError(f"gantry at {port}: {exc} (see [rig] workspace_mm, envelope_mm)") from None
    except (OSError, RuntimeError) as exc:  # TransportError, GrblFault
        raise DeviceOpenError(f"gantry at {port}: cannot connect: {type(exc).__name__}: {exc}") from None
    try:
        if rig_cfg.require_soft_limits and g.settings is not None and not g.settings.soft_limits:
            raise DeviceOpenError(
                f"gantry at {port}: soft limits are off ($20=0): set $20=1 (needs homing, $22=1) "
                "or run with --allow-no-soft-limits")
        if not g.position_known and rig_cfg.on_alarm == "refuse":
            raise DeviceOpenError(
                f"gantry at {port}: the port open reset the machine and its position is unknown"
                f"{' (Alarm)' if g.state == 'Alarm' else ''}: set [rig] on_alarm = \"home\" ($H; "
                "needs $22=1) or, without homing, \"unlock\" (accept the reported position)")
        from rig.session import ready_position

        ready_position(g, home=rig_cfg.on_alarm == "home", unlock=rig_cfg.on_alarm == "unlock")
    except DeviceOpenError:
        g.close()
        raise
    except (OSError, RuntimeError) as exc:
        g.close()
        raise DeviceOpenError(f"gantry at {port}: leaving the Alarm state failed: "
                              f"{type(exc).__name__}: {exc}") from None
    return g


def _open_biotac(rig_cfg: RigConfig) -> Any:
    from rig.biotac import BiotacReader, ReaderConfig

    port = rig_cfg.biotac_port
    try:
        return BiotacReader.open(port, ReaderConfig(stale_s=rig_cfg.biotac_stale_s),
                                 baudrate=rig_cfg.biotac_baudrate)
    except (OSError, RuntimeError) as exc:
        raise DeviceOpenError(f"biotac at {port}: cannot open: {type(exc).__name__}: {exc}") from None


def _open_camera(rig_cfg: RigConfig, calibration: Any) -> TrackedCamera:
    from rig.apriltag import TagTracker
    from rig.camera import Camera, CameraConfig

    src = rig_cfg.camera_source
    try:
        cam = Camera(src, CameraConfig(stale_s=rig_cfg.camera_stale_s))
    except (OSError, RuntimeError) as exc:
        raise DeviceOpenError(f"camera {src}: cannot open: {type(exc).__name__}: {exc}") from None
    tag = rig_cfg.tag_id if rig_cfg.tag_id is not None else int(calibration.tag_id)
    from rig.apriltag import check_image_size

    try:  # the calibration only holds for frames of the size it was made at
        frame = cam.read(timeout_s=5.0)
        check_image_size(calibration, frame.width, frame.height)
    except (OSError, RuntimeError) as exc:
        cam.close()
        raise DeviceOpenError(f"camera {src}: {type(exc).__name__}: {exc}") from None
    try:
        tracker = TagTracker(cam, calibration, tag_id=tag)
    except (TypeError, ValueError, RuntimeError) as exc:
        cam.close()
        raise DeviceOpenError(f"camera {src}: cannot track tag {tag}: {exc}") from None
    return TrackedCamera(cam, tracker)


def check_ports(rig_cfg: RigConfig) -> None:
    """Fail fast on a serial port or camera given as a path that does not exist (URLs and
    device indices are checked when they are opened)."""
    import os

    for device, where in (("gantry", rig_cfg.gantry_port), ("biotac", rig_cfg.biotac_port),
                          ("camera", rig_cfg.camera_source)):
        if where.startswith("/") and not os.path.exists(where):
            raise DeviceOpenError(f"{device} at {where}: no such port or file (see [rig] "
                                  f"{'camera' if device == 'camera' else device + '_port'})")


def load_calibration(rig_cfg: RigConfig) -> Any:
    from rig.calibration import Calibration, CalibrationFileError

    try:
        cal = Calibration.load(rig_cfg.calibration)
    except CalibrationFileError as exc:
        raise ConfigError(f"[rig] calibration: {exc}") from None
    if not cal.ok:
        raise ConfigError(f"[rig] calibration {rig_cfg.calibration}: residual {cal.rms_mm:.3f} mm "
                          f"RMS is over its threshold {cal.threshold_mm:.3f} mm: calibrate again")
    return cal


def open_rig_plant(rig_cfg: RigConfig, calibration: Any = None) -> Any:
    """Open the gantry, the BioTac reader and the camera with its tag tracker as a `RigPlant`.

    The calibration (loaded from `rig_cfg.calibration` when not given) is checked before any
    port is opened. On any failure whatever was opened is closed, gantry first, and a
    DeviceOpenError names the device."""
    from hapctl.loop.plants import RigPlant

    cal = calibration if calibration is not None else load_calibration(rig_cfg)
    check_ports(rig_cfg)
    opened: list[Any] = []
    try:
        opened.append(_open_gantry(rig_cfg))
        opened.append(_open_biotac(rig_cfg))
        opened.append(_open_camera(rig_cfg, cal))
    except BaseException:
        if opened:
            stop_gantry(opened[0])
        for dev in opened:  # gantry first
            _close_quietly(dev)
        raise
    gantry, tactile, poses = opened
    return RigPlant(gantry, tactile, poses)


# -- a run ----------------------------------------------------------------------------------


def _device_of(exc: BaseException) -> str:
    """Which device an exception came from, by the drivers' exception types."""
    from rig.biotac import BridgeError
    from rig.camera import CameraError
    from rig.grbl import GrblFault, PathError, WorkspaceError

    if isinstance(exc, GrblFault | PathError | WorkspaceError):
        return "gantry"
    if isinstance(exc, BridgeError):
        return "biotac"
    if isinstance(exc, CameraError):
        return "camera"
    return "rig"


def _driver_errors() -> tuple[type[BaseException], ...]:
    from rig.biotac import BridgeError
    from rig.camera import CameraError
    from rig.grbl import GrblFault, PathError, WorkspaceError
    from rig.transport import TransportError

    return (GrblFault, PathError, WorkspaceError, BridgeError, CameraError, TransportError,
            ConnectionError)


WARM_MODULES = ("torch", "torch.optim", "torch.nn.functional", "scipy.interpolate", "scipy.optimize",
                "scipy.ndimage", "filterpy.kalman", "mcap.writer", "mcap.records", "cv2",
                "hapctl.model", "hapctl.model.train", "hapctl.align", "hapctl.loop.engine",
                "hapctl.runs", "opt.limits", "opt.grid", "opt.planner", "opt.baselines",
                "rig.grbl", "rig.biotac", "rig.apriltag", "rig.camera")


def warm_up(cfg: Any) -> None:
    """Import and first-run what the loop uses, before any driver thread runs.

    The drivers' threads share the interpreter with the loop: a first import or a first
    optimiser step holds it for a tenth of a second or more, the jog stream then falls behind
    its plan and the GRBL driver's stream watchdog stops the machine."""
    import importlib

    import numpy as np

    for name in WARM_MODULES:
        try:
            importlib.import_module(name)
        except ImportError:  # an optional part: whoever needs it reports it
            pass
    from hapctl.model import entropy_map
    from hapctl.model.train import OnlineTrainer

    rng = np.random.default_rng(0)
    trainer = OnlineTrainer(cfg.model, seed=0)
    x0, y0, x1, y1 = cfg.model.workspace_mm
    n = 64
    c = np.column_stack([rng.uniform(x0, x1, n), rng.uniform(y0, y1, n),
                         np.zeros((n, cfg.model.cond_width - 2))])
    trainer.add(rng.uniform(0.2, 0.8, (n, cfg.model.data_dim)).astype(np.float32), c)
    trainer.train_steps(2)
    xs = np.linspace(x0, x1, 6)
    ys = np.linspace(y0, y1, 6)
    entropy_map(trainer.model, xs, ys, np.zeros((2, cfg.model.latent_dim)))


def settle(plant: Any, seconds: float = 0.5) -> None:
    """Let the streams run for `seconds` and drop what they delivered: what a port held from
    before it was opened, and frames stamped late while the process was starting up."""
    from hapctl.loop.engine import drain

    drain(plant)
    plant.advance(seconds)
    drain(plant)


def _into_workspace(gantry: Any, workspace: tuple[float, float, float, float], margin_mm: float = 1.0) -> None:
    """Move the carriage into the workspace (straight, at the safe feed) if it is outside it."""
    x, y = gantry.position_mm()
    x0, y0, x1, y1 = workspace
    xi = min(max(x, x0 + margin_mm), x1 - margin_mm)
    yi = min(max(y, y0 + margin_mm), y1 - margin_mm)
    if (xi, yi) != (x, y) and not (x0 <= x <= x1 and y0 <= y <= y1):
        gantry.move_to(xi, yi)
        gantry.wait(120.0)


def as_the_rig_runs_it(cfg: Any, workspace: tuple[float, float, float, float] | None = None) -> Any:
    """`cfg` as a rig session runs it: every plan ends at rest (the machine stops between
    episodes), positions normalised over the rig's `workspace` (once the gantry gives it)."""
    if workspace is not None:
        cfg = replace(cfg, model=replace(cfg.model, workspace_mm=workspace))
    return replace(cfg, planner=replace(cfg.planner, end_at_rest=True))


def run_on_rig(rig_cfg: RigConfig, cfg: Any, out_dir: str | Path, *, resume: bool = False,
               overwrite: bool = False, quiet: bool = False) -> dict[str, Any]:
    """Run `cfg.loop.strategy` on the rig drivers and store it in `out_dir`; returns the summary.

    `cfg` is a `hapctl.loop.run.RunConfig` (its `[sim]` table is not used). Bad input (config,
    calibration, a device that cannot be opened, a run directory that cannot be written) raises
    a ConfigError before anything moves; a driver fault during the run raises RigFault after
    the machine was stopped, with the complete episodes saved."""
    from hapctl.runs import RunStore

    # everything that can be checked without the devices, before the first port is opened
    cal = load_calibration(rig_cfg)
    check_ports(rig_cfg)
    out = Path(out_dir)
    if not resume and not overwrite and out.is_dir() and any(out.iterdir()):
        raise ConfigError(f"run directory {out} exists (give --overwrite to replace it, or "
                          "--resume to continue it)")
    store = None
    last = -1
    if resume:  # before the warm-up: a run that cannot be resumed fails at once
        from hapctl.loop.run import check_resumable

        # as the session will run it; [sim] is not used, [rig] (ports, devices) may change,
        # and the workspace is checked against the rig's once it is open
        check_resumable(out, as_the_rig_runs_it(cfg), ignore=("sim", "rig", "model.workspace_mm"))
        store, last = RunStore.resume(out)
    holder: dict[str, Any] = {"store": store}
    log = _DriverLog()
    try:
        with log:
            log.attach(store)
            try:
                warm_up(cfg)
                plant = open_rig_plant(rig_cfg, cal)
            except BaseException:
                log.attach(None)
                if store is not None:
                    store.close()
                raise
            return _run_session(plant, rig_cfg, cfg, cal, out, holder, last, overwrite, quiet, log)
    except _driver_errors() as exc:
        raise _as_fault(exc, holder["store"] is not None, out) from exc


class _DriverLog(logging.Handler):
    """While a run lasts, the drivers' log records (the `rig` logger) go to the run's log.txt
    instead of stderr (the CLI prints one error line); records before the store exists are
    kept and written once it does."""

    def __init__(self) -> None:
        super().__init__(logging.INFO)
        self.store: Any = None
        self._early: list[str] = []
        self._logger = logging.getLogger("rig")
        self._saved: tuple[int, bool] = (logging.NOTSET, True)

    def emit(self, record: logging.LogRecord) -> None:
        line = f"{record.levelname.lower()} {record.name}: {record.getMessage()}"
        try:
            if self.store is None:
                self._early.append(line)
                return
            while self._early:
                self.store.log(self._early.pop(0))
            self.store.log(line)
        except Exception:  # logging must never raise into a driver thread
            pass

    def attach(self, store: Any) -> None:
        self.store = store
        while self._early and store is not None:
            try:
                store.log(self._early.pop(0))
            except Exception:
                break

    def __enter__(self) -> _DriverLog:
        lg = self._logger
        self._saved = (lg.level, lg.propagate)
        lg.setLevel(logging.INFO)
        lg.propagate = False
        lg.addHandler(self)
        return self

    def __exit__(self, *exc: object) -> None:
        lg = self._logger
        lg.removeHandler(self)
        lg.setLevel(self._saved[0])
        lg.propagate = self._saved[1]
        self.store = None


def _run_session(plant: Any, rig_cfg: RigConfig, cfg: Any, cal: Any, out: Path,
                 holder: dict[str, Any], last: int, overwrite: bool, quiet: bool,
                 log: _DriverLog) -> dict[str, Any]:
    """The run on an open plant; whatever happens, the machine stops and every driver, the
    planner process and the store are closed (gantry first)."""
    from hapctl.loop.engine import Components, Explorer, summary_of
    from hapctl.loop.progress import Progress
    from hapctl.loop.run import _restore
    from hapctl.model.train import OnlineTrainer
    from hapctl.runs import RunStore
    from opt.limits import Limits

    wall0 = time.perf_counter()
    lc = cfg.loop
    explorer = None
    progress = Progress(quiet=quiet)
    try:
        g = plant.gantry
        lim = g.limits
        wx0, wy0, wx1, wy1 = (float(v) for v in lim.workspace_mm)
        workspace = (wx0, wy0, wx1, wy1)
        cfg = as_the_rig_runs_it(cfg, workspace)
        if holder["store"] is None:
            config = {k: v for k, v in cfg.to_mapping().items() if k != "sim"}
            config["rig"] = to_mapping(rig_cfg)
            meta = {"name": rig_cfg.scene, "workspace_mm": list(workspace), "plant": "rig",
                    "gantry": {"port": rig_cfg.gantry_port, "firmware": g.firmware,
                               "vmax_mm_s": list(lim.vmax_mm_s), "amax_mm_s2": list(lim.amax_mm_s2),
                               "envelope_mm": list(g.envelope_mm)},
                    "biotac": {"port": rig_cfg.biotac_port},
                    "camera": {"source": rig_cfg.camera_source, "tag_id": plant.poses.tag_id},
                    "calibration": {"file": rig_cfg.calibration, "created": cal.created,
                                    "rms_mm": cal.rms_mm}}
            holder["store"] = RunStore.create(out, config, {}, meta, overwrite=overwrite,
                                              strategy=lc.strategy, seed=lc.seed,
                                              scene_name=rig_cfg.scene)
        else:  # resuming: the model's conditions are normalised over the recorded workspace
            was = holder["store"].run().scene_meta.get("workspace_mm")
            if was is not None and any(abs(float(a) - b) > 1e-6 for a, b in zip(was, workspace, strict=True)):
                raise ConfigError(f"{out} was recorded over the workspace {list(was)} mm, the rig now "
                                  f"gives {list(workspace)} mm: resume with the same workspace")
        store = holder["store"]
        log.attach(store)
        _into_workspace(g, workspace)
        limits = Limits(vmax_mm_s=rig_cfg.plan_speed_fraction * min(lim.vmax_mm_s),
                        amax_mm_s2=rig_cfg.plan_accel_fraction * min(lim.amax_mm_s2),
                        workspace_mm=workspace)
        trainer = OnlineTrainer(cfg.model, seed=lc.seed)
        parts = Components(trainer, cfg.align, limits, cfg.planner, features=None, testset=None)
        progress.state.strategy = lc.strategy
        progress.state.budget_mm = lc.budget_mm
        explorer = Explorer(plant, lc, parts, store, progress)
        settle(plant)
        start = 0
        if last >= 0:
            start = _restore(explorer, store.run(), last)
            if explorer.spent_mm >= lc.budget_mm - 1e-6:
                return dict(store.run().summary or {})
        store.log(f"rig run: gantry {rig_cfg.gantry_port} (GRBL {g.firmware}), biotac "
                  f"{rig_cfg.biotac_port}, camera {rig_cfg.camera_source} (tag "
                  f"{plant.poses.tag_id}), workspace {list(workspace)} mm, from episode {start}")
        with progress:
            results = explorer.run(start_episode=start)
            g.wait(30.0)  # the end of the last path; the machine rests while the model consolidates
            consolidated = explorer.consolidate()
        run = store.run()
        summary = summary_of([dict(e.metrics) for e in run.episodes], time.perf_counter() - wall0,
                             consolidated)
        summary.update({"strategy": lc.strategy, "scene": rig_cfg.scene, "seed": lc.seed,
                        "budget_mm": lc.budget_mm, "run_dir": str(out),
                        "episodes_this_session": len(results), "plant": "rig",
                        "final_state": g.state, "final_position_mm": list(g.position_mm()),
                        "plan_vmax_mm_s": limits.vmax_mm_s, "plan_amax_mm_s2": limits.amax_mm_s2,
                        **_tracking_summary(getattr(g, "tracking_history", []))})
        store.write_summary(summary)
        return summary
    except BaseException as exc:
        if holder["store"] is not None:
            try:
                holder["store"].log(f"stopped by {type(exc).__name__}: {exc}")
            except Exception:
                pass
        raise
    finally:
        plant.close()  # RigPlant.close stops the machine first, whatever happened
        if explorer is not None:
            explorer.close()
        if holder["store"] is not None:
            log.attach(None)  # the drivers are closed: nothing logs into a closed store
            holder["store"].close()


def _as_fault(exc: BaseException, have_store: bool, out_dir: str | Path) -> RigFault:
    device = _device_of(exc)
    n = 0
    if have_store:
        try:
            from hapctl.runs import load

            n = len(load(out_dir).episodes)
        except Exception:
            n = 0
    from rig.grbl import GrblDisconnected

    stopped = ("the link is gone: the machine stops within the motion already queued"
               if isinstance(exc, GrblDisconnected) else "the machine was stopped")
    msg = (f"{device}: {type(exc).__name__}: {exc}; {stopped}; {n} complete "
           f"episode{'s' if n != 1 else ''} saved in {out_dir}"
           + (" (continue with --resume)" if n else ""))
    return RigFault(device, exc, msg)


__all__ = [
    "DeviceOpenError",
    "RigConfig",
    "RigFault",
    "TrackedCamera",
    "load_rig_run_config",
    "open_rig_plant",
    "rig_config_from_mapping",
    "run_on_rig",
]
