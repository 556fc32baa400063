"""The simulated world: the token, the gantry carriage, the compliant mount, the fingertip.

PyBullet runs in DIRECT mode with an explicit `physicsClientId` on every call (several worlds in
one process do not interfere), at a fixed step (default 1 kHz), without gravity (the mount's
spring law below is the net force at the tip, the finger's weight included, as a force gauge
measures a preload). Everything in PyBullet is in SI units (m, kg, N); the API is in mm.

Bodies. The token is a static `GEOM_HEIGHTFIELD` at the scene's grid (0.5 mm cells). The
gantry-and-mount is one multibody on a fixed base: a prismatic X joint and a prismatic Y joint
(the carriage, set kinematically every step to the commanded position *and velocity*, so that
friction sees the true sliding speed), and a vertical prismatic joint with its default motor
disabled: the compliant mount. Every step the mount's spring force is re-applied as a joint
force, `F = preload + k q + c dq/dt` pressing the tip down, with q the deflection (0 at the
lower stop, `travel_mm` at the upper one; the joint limits are the stops). The mount is the
paper's pivoting compliant base: 1.25 N preload, 0.39 N/mm, about 6 mm of travel; the lever is
long enough that a linear joint represents its few degrees of rotation.

The fingertip (a 7 mm hemisphere on a 7 mm cylinder, long axis at the mount angle) never
rotates, which allows an exact shortcut (`contact_model="envelope"`, the default): the token
heightfield is replaced by its configuration-space surface, the height map dilated by the
fingertip's underside (for each grid point, the highest the tip's hemisphere centre must sit so
that no part of the fingertip penetrates the token), and PyBullet collides a small probe sphere
(1 mm) centred on the hemisphere centre with the envelope of a fingertip 1 mm thinner (a ball
swept over the thinner fingertip is the fingertip, so the probe's centre rests exactly where the
hemisphere centre would). Contact normals, normal forces
and friction are those of the real shape (for a translating body the configuration-space normal
is the contact normal), the 0.5 mm resolution is kept, and the broadphase sees a handful of
triangles per step instead of ~1500 for a 7 mm sphere on 0.5 mm cells (which ran at ~4-6 k
steps/s here, below the real-time target). `contact_model="direct"` collides the fingertip's
capsule with the raw token heightfield instead; it is slower and serves to check the shortcut.

Contact forces. PyBullet resolves the normal contact (rigid for hard materials; a contact
stiffness in N/mm for the compliant ones, leather, tape, leaf: the token's stiffness is switched
to that of the material under the tip). The window's normal force comes from the mount's
momentum balance (the spring force applied plus the change of momentum of the moving mass,
divided by the contact normal's vertical component), which is what the contact delivered;
PyBullet's per-point normal forces also carry position-correction impulses that scatter from
step to step while sliding. Friction is Coulomb's law with the coefficient of the material
under the tip, against the sliding velocity in the contact plane (regularised below 1 mm/s), and
its vertical part acts on the mount: the carriage is kinematic, so PyBullet's own friction
would only reach the motion through the solver's tilted persistent contacts (a few per cent of
spurious normal force on flat acrylic); it is off. The contact normal of the envelope model is
the configuration-space surface's, which is exact.

The sensor model (`sim.sensor`) reads the contact state of each 10 ms window; the camera
(`sim.camera`) renders frames on its own clock; ground truth is recorded beside every stream.
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
from collections import OrderedDict
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from sim.camera import CameraConfig, CameraModel, TagLayout
from sim.clocks import ClockConfig, DeviceClock
from sim.materials import Material, SimConfigError
from sim.scenes import Scene
from sim.sensor import BioTacModel, FingerGeometry, FootprintGrid, SensorConfig, SkinLoad, skin_load

HARD_STIFFNESS_N_M = 1.0e6  # contact stiffness standing for a hard material (1000 N/mm)
STICK_SPEED_MM_S = 1.0  # below this sliding speed Coulomb friction is regularised (sticking)
CONTACT_THRESHOLD_M = 2.0e-4  # contact pairs are looked for within 0.2 mm (the default 2 cm would gather
#                               every triangle within 2 cm of the probe: ~12 k per step)


class WorldConfigError(SimConfigError):
    """An invalid World configuration value (the message names the field)."""


class CarriageError(ValueError):
    """A carriage command the world cannot execute: not finite, off the scene grid, or a jump."""


def _positive(value: float, name: str, hi: float = math.inf) -> None:
    if not (math.isfinite(value) and 0.0 < value <= hi):
        raise WorldConfigError(f"{name}: must be > 0{'' if math.isinf(hi) else f' and <= {hi}'}, got {value}")


@dataclass(frozen=True)
class MountConfig:
    """The compliant mount between carriage and fingertip."""

    preload_n: float = 1.25  # force at zero deflection (N), the paper's
    spring_n_mm: float = 0.39  # spring rate (N/mm), the paper's
    travel_mm: float = 6.0  # deflection range (mm), the paper's
    press_depth_mm: float = 2.0  # how far below the token surface the tip would reach unloaded:
    #                              the deflection on flat acrylic (2 mm: 2.03 N)
    moving_mass_kg: float = 0.04  # BioTac (~30 g) and the moving part of the mount
    damping_n_s_m: float = 2.0  # viscous friction of the pivot (N s/m)

    def __post_init__(self) -> None:
        _positive(self.preload_n, "mount.preload_n", 50.0)
        _positive(self.spring_n_mm, "mount.spring_n_mm", 100.0)
        _positive(self.travel_mm, "mount.travel_mm", 50.0)
        _positive(self.press_depth_mm, "mount.press_depth_mm", self.travel_mm)
        _positive(self.moving_mass_kg, "mount.moving_mass_kg", 10.0)
        if not (math.isfinite(self.damping_n_s_m) and 0.0 <= self.damping_n_s_m <= 1e3):
            raise WorldConfigError(f"mount.damping_n_s_m: must be within 0..1000, got {self.damping_n_s_m}")


@dataclass(frozen=True)
class WorldConfig:
    """Settings of a simulated world; units in the names."""

    physics_hz: float = 1000.0
    tactile_hz: float = 100.0  # must divide physics_hz
    camera: bool = False  # render 30 Hz frames (expensive); False for fast lockstep runs
    camera_hz: float = 30.0
    camera_latency_s: float = 0.05  # mid-exposure to delivery to the host
    camera_latency_jitter_s: float = 0.004  # rms jitter of that latency
    camera_drop_prob: float = 0.02  # probability that a frame is dropped
    mount: MountConfig = field(default_factory=MountConfig)
    finger: FingerGeometry = field(default_factory=FingerGeometry)
    sensor: SensorConfig = field(default_factory=SensorConfig)
    camera_params: CameraConfig = field(default_factory=CameraConfig)
    # the BioTac bridge's micros() since its boot, a quartz 40 ppm fast
    tactile_clock: ClockConfig = field(default_factory=lambda: ClockConfig(offset_s=3.217, drift_ppm=40.0, resolution_s=1e-6))
    # the camera's device clock: an unrelated offset, another drift, driver jitter
    camera_clock: ClockConfig = field(default_factory=lambda: ClockConfig(offset_s=1815.4, drift_ppm=-25.0, jitter_s=0.0005, resolution_s=1e-6))
    contact_model: Literal["envelope", "direct"] = "envelope"
    probe_radius_mm: float = 1.0  # the probe sphere of the envelope contact model
    solver_iterations: int = 10
    start_mm: tuple[float, float] | None = None  # initial carriage position; None: workspace centre
    settle_s: float = 0.3  # settling of the mount at the start (not part of the streams)
    max_speed_mm_s: float = 2000.0  # a command implying more than this is refused (a jump)

    def __post_init__(self) -> None:
        _positive(self.physics_hz, "physics_hz", 20000.0)
        _positive(self.tactile_hz, "tactile_hz", self.physics_hz)
        ratio = self.physics_hz / self.tactile_hz
        if abs(ratio - round(ratio)) > 1e-9:
            raise WorldConfigError(f"tactile_hz: must divide physics_hz ({self.physics_hz}), got {self.tactile_hz}")
        _positive(self.camera_hz, "camera_hz", 240.0)
        if 1.0 / self.camera_hz < self.camera_params.exposure_s:
            raise WorldConfigError(f"camera_hz: a frame period shorter than the exposure ({self.camera_params.exposure_s} s)")
        if not (math.isfinite(self.camera_latency_s) and 0.0 <= self.camera_latency_s <= 2.0):
            raise WorldConfigError(f"camera_latency_s: must be within 0..2 s, got {self.camera_latency_s}")
        if not (math.isfinite(self.camera_latency_jitter_s) and 0.0 <= self.camera_latency_jitter_s <= 0.5):
            raise WorldConfigError(f"camera_latency_jitter_s: must be within 0..0.5 s, got {self.camera_latency_jitter_s}")
        if not (math.isfinite(self.camera_drop_prob) and 0.0 <= self.camera_drop_prob < 1.0):
            raise WorldConfigError(f"camera_drop_prob: must be within 0..1 (exclusive), got {self.camera_drop_prob}")
        if self.contact_model not in ("envelope", "direct"):
            raise WorldConfigError(f"contact_model: expected envelope or direct, got {self.contact_model!r}")
        _positive(self.probe_radius_mm, "probe_radius_mm", self.finger.radius_mm - 2.0)
        if not (isinstance(self.solver_iterations, int) and 1 <= self.solver_iterations <= 500):
            raise WorldConfigError(f"solver_iterations: must be an integer in 1..500, got {self.solver_iterations!r}")
        if self.start_mm is not None and not (len(self.start_mm) == 2 and all(math.isfinite(v) for v in self.start_mm)):
            raise WorldConfigError(f"start_mm: expected two finite numbers, got {self.start_mm!r}")
        if not (math.isfinite(self.settle_s) and 0.0 <= self.settle_s <= 10.0):
            raise WorldConfigError(f"settle_s: must be within 0..10 s, got {self.settle_s}")
        _positive(self.max_speed_mm_s, "max_speed_mm_s")


@dataclass(frozen=True, slots=True)
class TactileSample:
    """One 100 Hz electrode sample and its ground truth."""

    seq: int
    t_true_s: float  # sim time at the end of the sample window
    t_device_s: float  # the sensor's own clock at that moment
    counts: np.ndarray  # (19,) int64 in 0..4095
    x_mm: float  # carriage at the end of the window (ground truth)
    y_mm: float
    force_n: float  # mean normal force over the window
    friction_n: tuple[float, float, float]  # mean friction force on the tip, scene frame
    deflection_mm: float  # mean mount deflection
    speed_mm_s: float  # mean carriage speed over the window
    material: str  # material under the load centroid ("" when not in contact)
    response_counts: np.ndarray  # (19,) the noiseless, drift-free electrode change

    @property
    def t_host_s(self) -> float:
        """In lockstep simulation the host clock is the simulated time."""
        return self.t_true_s


@dataclass(frozen=True, slots=True)
class CameraFrame:
    """One camera frame and its ground truth."""

    index: int
    t_exposure_true_s: float  # mid-exposure, sim time
    t_device_s: float  # mid-exposure on the camera's clock
    t_deliver_s: float  # when a host receives it (mid-exposure + latency), sim time
    image: np.ndarray  # (H, W) uint8
    true_x_mm: float  # carriage at mid-exposure
    true_y_mm: float


# --------------------------------------------------------------------------------------------
# the configuration-space surface


_ENVELOPES: OrderedDict[tuple, tuple[np.ndarray, tuple[np.ndarray, np.ndarray, np.ndarray]]] = OrderedDict()


def _scene_key(scene: Scene) -> str:
    h = hashlib.blake2b(digest_size=16)
    h.update(np.ascontiguousarray(scene.height_mm).tobytes())
    h.update(repr((scene.height_mm.shape, scene.origin_mm, scene.cell_mm)).encode())
    return h.hexdigest()


def contact_envelope(scene: Scene, finger: FingerGeometry, press_depth_mm: float) -> tuple[np.ndarray, tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """The height (mm) at which the fingertip's hemisphere centre rests above each grid cell
    centre (the height map dilated by the fingertip's underside), and the structuring element
    used. Offsets of the fingertip more than `max height + press depth` above its lowest point
    can never touch (the centre never sits lower than `radius - press depth`) and are left out.
    Cached per scene heights and geometry."""
    rise = float(scene.height_mm.max()) + press_depth_mm + 0.5
    key = (_scene_key(scene), finger, round(rise, 6))
    hit = _ENVELOPES.get(key)
    if hit is not None:
        _ENVELOPES.move_to_end(key)
        return hit
    element = finger.element(scene.cell_mm, rise)
    di, dj, dz = element
    h = scene.height_mm
    ny, nx = h.shape
    pad = int(max(np.abs(di).max(), np.abs(dj).max()))
    low = float(h.min()) - 100.0
    hp = np.full((ny + 2 * pad, nx + 2 * pad), low)
    hp[pad : pad + ny, pad : pad + nx] = h
    env = np.full((ny, nx), low + finger.radius_mm)
    for a, b, z in zip(di, dj, dz, strict=True):
        np.maximum(env, hp[pad + a : pad + a + ny, pad + b : pad + b + nx] - z, out=env)
    _ENVELOPES[key] = (env, element)
    while len(_ENVELOPES) > 8:
        _ENVELOPES.popitem(last=False)
    return env, element


def _quat_z_to(u: np.ndarray) -> list[float]:
    """Quaternion (x, y, z, w) rotating +z onto the unit vector u."""
    z = np.array([0.0, 0.0, 1.0])
    axis = np.cross(z, u)
    s = float(np.linalg.norm(axis))
    c = float(z @ u)
    if s < 1e-12:
        return [0.0, 0.0, 0.0, 1.0] if c > 0 else [1.0, 0.0, 0.0, 0.0]
    axis /= s
    ang = math.atan2(s, c)
    return [*(axis * math.sin(ang / 2)).tolist(), math.cos(ang / 2)]


class _Window:
    """Running sums of the contact state over the current 10 ms tactile window."""

    __slots__ = ("f", "fa", "fnz", "frx", "fry", "frz", "k", "poses", "q", "qd0", "qmax", "qmin", "v", "x", "y", "z")

    def __init__(self) -> None:
        self.reset(0.0)

    def reset(self, qd0: float) -> None:
        self.k = 0
        self.qd0 = qd0
        self.f = self.fa = self.fnz = self.frx = self.fry = self.frz = 0.0
        self.v = self.q = self.x = self.y = self.z = 0.0
        self.qmin, self.qmax = math.inf, -math.inf
        self.poses: list[tuple[float, float, float]] = []


class World:
    """One simulated gantry, mount, fingertip, token and camera (see the module docstring).

    Drive it in lockstep: `step(x_mm, y_mm)` once per physics step with the carriage setpoint;
    `poll_tactile()` and `poll_frames()` return what completed since the last call."""

    def __init__(self, scene: Scene, config: WorldConfig | None = None, seed: int = 0,
                 noise_seed: int | None = None) -> None:
        """`seed` fixes everything random, the BioTac unit (baselines, gains) included;
        `noise_seed`, when given, draws the same unit's noise and drift from another stream
        (a second pass of the same sensor over the same path, with independent noise)."""
        import pybullet as p

        if not isinstance(scene, Scene):
            raise WorldConfigError(f"scene: expected a sim.scenes.Scene, got {type(scene).__name__}")
        if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
            raise WorldConfigError(f"seed: expected a non-negative integer, got {seed!r}")
        self.scene = scene
        self.config = cfg = config or WorldConfig()
        self.seed = int(seed)
        self.dt_s = 1.0 / cfg.physics_hz
        self.time_s = 0.0
        self._p = p
        self._cid = -1
        r_sensor, r_camera, r_drop, r_tclock, r_cclock = (np.random.default_rng(s) for s in np.random.SeedSequence(self.seed).spawn(5))
        self.finger = cfg.finger
        self.sensor = BioTacModel(cfg.sensor, cfg.finger, r_sensor)
        if noise_seed is not None:
            if isinstance(noise_seed, bool) or not isinstance(noise_seed, int | np.integer) or noise_seed < 0:
                raise WorldConfigError(f"noise_seed: expected a non-negative integer, got {noise_seed!r}")
            self.sensor.reseed_noise(np.random.default_rng(np.random.SeedSequence([self.seed, int(noise_seed), 7919])))
        self.tactile_clock = DeviceClock(cfg.tactile_clock, r_tclock)
        self.camera_clock = DeviceClock(cfg.camera_clock, r_cclock)
        self._rng_drop = r_drop
        self._camera = CameraModel(cfg.camera_params, scene.token_mm, -scene.carrier_thickness_mm, r_camera) if cfg.camera else None
        self._camera_cfg = cfg.camera_params
        self._camera_rng = r_camera

        m = cfg.mount
        self._preload = m.preload_n
        self._k = m.spring_n_mm * 1000.0  # N/m
        self._c = m.damping_n_s_m
        env, element = contact_envelope(scene, cfg.finger, m.press_depth_mm)
        self._element = element
        self._footprint = FootprintGrid(cfg.finger, scene.height_mm, scene.origin_mm, scene.cell_mm, element)
        self._envelope = env
        self._cell = (0, 0)
        self._grad: tuple[np.ndarray, np.ndarray] | None = None
        if cfg.contact_model == "envelope":
            gy, gx = np.gradient(env, scene.cell_mm)
            self._grad = (gx, gy)
        r_mm = cfg.finger.radius_mm
        self._zc0_mm = r_mm - m.press_depth_mm  # hemisphere centre height at zero deflection
        x0, y0, x1, y1 = scene.extent_mm
        margin = r_mm + 0.5
        self._bounds = (x0 + margin, y0 + margin, x1 - margin, y1 - margin)

        self._cid = p.connect(p.DIRECT)
        if self._cid < 0:
            raise RuntimeError("pybullet could not open a DIRECT client")
        cid = self._cid
        p.setGravity(0.0, 0.0, 0.0, physicsClientId=cid)
        p.setTimeStep(self.dt_s, physicsClientId=cid)
        p.setPhysicsEngineParameter(numSolverIterations=cfg.solver_iterations, deterministicOverlappingPairs=1, contactBreakingThreshold=CONTACT_THRESHOLD_M, physicsClientId=cid)

        ny, nx = scene.shape
        if cfg.contact_model == "envelope":
            # the fingertip is a probe ball swept over a thinner fingertip (radius - probe): the
            # probe, resting on that thinner fingertip's envelope, has its centre exactly where
            # the real fingertip's hemisphere centre rests (Minkowski sums add)
            thin = dataclasses.replace(cfg.finger, radius_mm=cfg.finger.radius_mm - cfg.probe_radius_mm)
            surface_mm, _ = contact_envelope(scene, thin, m.press_depth_mm + cfg.probe_radius_mm)
        else:
            surface_mm = scene.height_mm
        hm = np.ascontiguousarray(surface_mm, dtype=float) / 1000.0
        cell_m = scene.cell_mm / 1000.0
        shape = p.createCollisionShape(
            p.GEOM_HEIGHTFIELD,
            meshScale=[cell_m, cell_m, 1.0],
            heightfieldData=hm.ravel().tolist(),
            numHeightfieldRows=nx,
            numHeightfieldColumns=ny,
            physicsClientId=cid,
        )
        centre = [(x0 + nx / 2 * scene.cell_mm) / 1000.0, (y0 + ny / 2 * scene.cell_mm) / 1000.0, (float(hm.min()) + float(hm.max())) / 2.0]
        self._token = p.createMultiBody(0, shape, basePosition=centre, physicsClientId=cid)

        if cfg.contact_model == "envelope":
            tip = p.createCollisionShape(p.GEOM_SPHERE, radius=cfg.probe_radius_mm / 1000.0, physicsClientId=cid)
        else:
            axis = cfg.finger.axes[0]
            length_m = cfg.finger.length_mm / 1000.0
            tip = p.createCollisionShape(
                p.GEOM_CAPSULE,
                radius=r_mm / 1000.0,
                height=length_m,
                collisionFramePosition=(-axis * length_m / 2.0).tolist(),
                collisionFrameOrientation=_quat_z_to(-axis),
                physicsClientId=cid,
            )
        self._body = p.createMultiBody(
            0,
            -1,
            basePosition=[0.0, 0.0, self._zc0_mm / 1000.0],
            linkMasses=[5.0, 5.0, m.moving_mass_kg],
            linkCollisionShapeIndices=[-1, -1, tip],
            linkVisualShapeIndices=[-1, -1, -1],
            linkPositions=[[0.0, 0.0, 0.0]] * 3,
            linkOrientations=[[0.0, 0.0, 0.0, 1.0]] * 3,
            linkInertialFramePositions=[[0.0, 0.0, 0.0]] * 3,
            linkInertialFrameOrientations=[[0.0, 0.0, 0.0, 1.0]] * 3,
            linkParentIndices=[0, 1, 2],
            linkJointTypes=[p.JOINT_PRISMATIC] * 3,
            linkJointAxis=[[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
            physicsClientId=cid,
        )
        for j in range(3):
            p.setJointMotorControl2(self._body, j, p.VELOCITY_CONTROL, force=0.0, physicsClientId=cid)
            p.changeDynamics(self._body, j, linearDamping=0.0, angularDamping=0.0, jointDamping=0.0, physicsClientId=cid)
        p.changeDynamics(self._body, 2, jointLowerLimit=0.0, jointUpperLimit=m.travel_mm / 1000.0, lateralFriction=0.0, physicsClientId=cid)
        self._material_idx = -1
        self._mu = 0.0

        self._spp = round(cfg.physics_hz / cfg.tactile_hz)
        self._win = _Window()
        n_poses = min(cfg.sensor.footprint_poses, self._spp)
        # one pose: the window's mean pose; more: evenly spread steps of the window
        self._pose_steps = frozenset() if n_poses == 1 else frozenset(np.round(np.linspace(self._spp - 1, 0, n_poses)).astype(int).tolist())
        self._seq = 0
        self._tactile: list[TactileSample] = []
        self._frames: list[CameraFrame] = []
        self._steps = 0
        self._force = 0.0
        self._force_nz = 0.0
        self._friction = (0.0, 0.0, 0.0)
        self._q = 0.0
        self._qd = 0.0
        hist = 512
        self._hist_t = np.zeros(hist)
        self._hist_x = np.zeros(hist)
        self._hist_y = np.zeros(hist)
        self._frame_index = 0
        start = cfg.start_mm
        if start is None:
            wx0, wy0, wx1, wy1 = scene.workspace_mm
            start = ((wx0 + wx1) / 2.0, (wy0 + wy1) / 2.0)
        self._x = self._y = 0.0
        self.teleport(start[0], start[1], settle_s=cfg.settle_s)

    # -- geometry and layout --------------------------------------------------------------------
    @property
    def physics_client_id(self) -> int:
        return self._cid

    @property
    def workspace_mm(self) -> tuple[float, float, float, float]:
        return self.scene.workspace_mm

    def _camera_model(self) -> CameraModel:
        if self._camera is None:  # geometry only: a model without frames
            self._camera = CameraModel(self._camera_cfg, self.scene.token_mm, -self.scene.carrier_thickness_mm, self._camera_rng)
        return self._camera

    @property
    def camera_intrinsics(self) -> tuple[np.ndarray, np.ndarray, tuple[int, int]]:
        """(K 3x3 in pixels, distortion coefficients (5,), (width, height))."""
        return self._camera_model().intrinsics

    @property
    def camera_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """(R, t): a scene point X (mm) is at R X + t in camera coordinates (mm)."""
        return self._camera_model().pose

    @property
    def tag_layout(self) -> TagLayout:
        return self._camera_model().layout

    # -- state ------------------------------------------------------------------------------------
    def contact_force_n(self) -> float:
        """Total normal force on the fingertip at the last step (N)."""
        return self._force

    def friction_force_n(self) -> tuple[float, float, float]:
        """Friction force on the fingertip at the last step, scene frame (N)."""
        return self._friction

    def mount_deflection_mm(self) -> float:
        """Mount deflection: 0 at the lower stop, up to travel_mm."""
        return self._q * 1000.0

    def fingertip_height_mm(self) -> float:
        """Height of the fingertip's lowest point (with the mount as it is) above the token's top
        face: 0 resting on flat acrylic (skin indentation aside), -press_depth when hanging free."""
        return self._zc0_mm + self._q * 1000.0 - self.finger.radius_mm

    def carriage_mm(self) -> tuple[float, float]:
        return self._x, self._y

    def material_under_tip(self) -> Material:
        return self.scene.material_at(self._x, self._y)

    # -- motion -----------------------------------------------------------------------------------
    def _check_xy(self, x_mm: float, y_mm: float) -> None:
        if not (math.isfinite(x_mm) and math.isfinite(y_mm)):
            raise CarriageError(f"carriage command ({x_mm}, {y_mm}) is not finite")
        bx0, by0, bx1, by1 = self._bounds
        if not (bx0 <= x_mm <= bx1 and by0 <= y_mm <= by1):
            raise CarriageError(f"carriage command ({x_mm:.2f}, {y_mm:.2f}) mm leaves the scene grid (allowed x {bx0:.1f}..{bx1:.1f}, y {by0:.1f}..{by1:.1f})")

    def teleport(self, x_mm: float, y_mm: float, settle_s: float = 0.3) -> None:
        """Place the carriage at (x, y) at rest and let the mount settle there, without
        simulating the move. Simulated time and the streams do not advance; a partial tactile
        window is discarded."""
        x_mm, y_mm = float(x_mm), float(y_mm)
        self._check_xy(x_mm, y_mm)
        p, cid, body = self._p, self._cid, self._body
        i, j = self.scene.index(x_mm, y_mm)
        q0 = min(max(self._envelope[i, j] - self._zc0_mm, 0.0), self.config.mount.travel_mm) / 1000.0
        p.resetJointState(body, 0, x_mm / 1000.0, 0.0, physicsClientId=cid)
        p.resetJointState(body, 1, y_mm / 1000.0, 0.0, physicsClientId=cid)
        p.resetJointState(body, 2, q0, 0.0, physicsClientId=cid)
        self._x, self._y, self._q, self._qd = x_mm, y_mm, q0, 0.0
        self._update_material()
        for _ in range(round(settle_s / self.dt_s)):
            self._physics(x_mm, y_mm, 0.0, 0.0)
        self._hist_t[:] = self.time_s
        self._hist_x[:] = x_mm
        self._hist_y[:] = y_mm
        self._win.reset(0.0)

    def _update_material(self) -> None:
        self._cell = cell = self.scene.index(self._x, self._y)
        k = int(self.scene.material[cell])
        if k == self._material_idx:
            return
        self._material_idx = k
        mat = self.scene.materials[k]
        stiff = HARD_STIFFNESS_N_M if mat.hard else mat.stiffness_n_mm * 1000.0
        damping = 2.0 * math.sqrt(stiff * self.config.mount.moving_mass_kg)  # critically damped: no bounce
        self._mu = mat.friction
        self._p.changeDynamics(self._token, -1, lateralFriction=0.0, contactStiffness=stiff, contactDamping=damping, physicsClientId=self._cid)

    def _physics(self, x_mm: float, y_mm: float, vx: float, vy: float) -> float:
        """One PyBullet step; returns the vertical force the mount applied (N, down positive):
        the spring, minus the vertical part of the last step's friction."""
        p, cid, body = self._p, self._cid, self._body
        p.resetJointState(body, 0, x_mm * 1e-3, vx * 1e-3, physicsClientId=cid)
        p.resetJointState(body, 1, y_mm * 1e-3, vy * 1e-3, physicsClientId=cid)
        force = self._preload + self._k * self._q + self._c * self._qd - self._friction[2]
        p.setJointMotorControl2(body, 2, p.TORQUE_CONTROL, force=-force, physicsClientId=cid)
        p.stepSimulation(physicsClientId=cid)
        self._q, self._qd = p.getJointState(body, 2, physicsClientId=cid)[:2]
        fn = nx = ny = nz = 0.0
        for c in p.getContactPoints(body, self._token, 2, -1, physicsClientId=cid):
            f = c[9]
            n = c[7]  # contact normal on the token, pointing at the fingertip
            fn += f
            nx += f * n[0]
            ny += f * n[1]
            nz += f * n[2]
        self._force = fn
        if fn > 0.0:
            if self._grad is not None:
                # the configuration-space surface's normal is the contact normal; PyBullet's
                # persistent contact points tilt theirs while sliding (a solver artefact)
                gx, gy = self._grad
                i, j = self._cell
                nx, ny, nz = -float(gx[i, j]), -float(gy[i, j]), 1.0
            norm = math.sqrt(nx * nx + ny * ny + nz * nz)
            nx, ny, nz = nx / norm, ny / norm, nz / norm
            self._force_nz = fn * nz
            # Coulomb friction on the tip, against its sliding velocity in the contact plane
            vz = self._qd * 1000.0
            vn = vx * nx + vy * ny + vz * nz
            tx, ty, tz = vx - vn * nx, vy - vn * ny, vz - vn * nz
            vt = math.sqrt(tx * tx + ty * ty + tz * tz)
            scale = -self._mu * fn / max(vt, STICK_SPEED_MM_S)
            self._friction = (scale * tx, scale * ty, scale * tz)
        else:
            self._force_nz = 0.0
            self._friction = (0.0, 0.0, 0.0)
        return force

    def step(self, x_mm: float, y_mm: float) -> None:
        """One physics step with the carriage (mount base) commanded kinematically to (x, y),
        scene frame; its velocity is the change over the step."""
        x_mm, y_mm = float(x_mm), float(y_mm)
        self._check_xy(x_mm, y_mm)
        dt = self.dt_s
        vx = (x_mm - self._x) / dt
        vy = (y_mm - self._y) / dt
        speed = math.hypot(vx, vy)
        if speed > self.config.max_speed_mm_s:
            raise CarriageError(f"carriage command jumps {speed * dt:.3f} mm in one {dt * 1e3:g} ms step ({speed:.0f} mm/s > max_speed_mm_s {self.config.max_speed_mm_s:g}); use teleport() to place it")
        self._x, self._y = x_mm, y_mm
        self._update_material()
        w = self._win
        if w.k == 0:
            w.reset(self._qd)
        applied = self._physics(x_mm, y_mm, vx, vy)
        self._steps += 1
        self.time_s = self._steps * dt
        h = self._steps % len(self._hist_t)
        self._hist_t[h], self._hist_x[h], self._hist_y[h] = self.time_s, x_mm, y_mm
        q_mm = self._q * 1000.0
        z_mm = self._zc0_mm + q_mm
        fr = self._friction
        w.x += x_mm
        w.y += y_mm
        w.z += z_mm
        w.f += self._force
        w.fnz += self._force_nz
        w.fa += applied
        w.frx += fr[0]
        w.fry += fr[1]
        w.frz += fr[2]
        w.v += speed
        w.q += q_mm
        w.qmin = min(w.qmin, q_mm)
        w.qmax = max(w.qmax, q_mm)
        if w.k in self._pose_steps:
            w.poses.append((x_mm, y_mm, z_mm))
        w.k += 1
        if w.k == self._spp:
            self._emit_tactile()
            w.k = 0
        if self._camera is not None and self.config.camera:
            self._camera_due()

    def run(self, x_mm: np.ndarray, y_mm: np.ndarray) -> None:
        """Step once per element of the setpoint arrays."""
        for x, y in zip(np.asarray(x_mm, dtype=float), np.asarray(y_mm, dtype=float), strict=True):
            self.step(x, y)

    # -- tactile ----------------------------------------------------------------------------------
    def window_normal_force(self) -> float:
        """Mean normal force over the tactile window just completed (N).

        From the mount's momentum balance (spring force applied plus the change of momentum of
        the moving mass), which is what the contact delivered, divided by the mean contact
        normal's vertical component after removing the friction's vertical part. PyBullet's
        per-point normal forces include position-correction impulses that move nothing and
        scatter from step to step while sliding; the momentum balance does not. At a stop of
        the mount, where the joint limit also pushes, the reported forces are used."""
        w = self._win
        m = self.config.mount
        n = self._spp
        reported = w.f / n
        if reported <= 0.0:
            return 0.0
        if w.qmin <= 1e-4 or w.qmax >= m.travel_mm - 1e-4:
            return reported
        t_win = n * self.dt_s
        vertical = w.fa / n + m.moving_mass_kg * (self._qd - w.qd0) / t_win
        nz = w.fnz / w.f
        if nz < 0.2:
            return reported
        return max(vertical / nz, 0.0)

    def _emit_tactile(self) -> None:
        w = self._win
        cfg = self.config.sensor
        n = self._spp
        mean_f = self.window_normal_force()
        friction = np.array([w.frx / n, w.fry / n, w.frz / n])
        speed = w.v / n
        material = ""
        load = SkinLoad.empty(speed)
        if mean_f > cfg.contact_threshold_n:
            poses = np.array(w.poses) if w.poses else np.array([[w.x / n, w.y / n, w.z / n]])
            sc = self.scene
            rel, loads, xys = skin_load(self._footprint, cfg.skin_stiffness_n_mm, poses, np.full(len(poses), mean_f))
            if len(loads):
                loads = loads * (mean_f / loads.sum())
                cx, cy = (xys * loads[:, None]).sum(axis=0) / loads.sum()
                mat = sc.material_at(cx, cy)
                material = mat.name
                load = SkinLoad(
                    points=self.finger.to_sensor(rel),
                    forces=loads,
                    normal_n=mean_f,
                    friction_n=friction,
                    speed_mm_s=speed,
                    centroid_xy_mm=(float(cx), float(cy)),
                    texture_amplitude_um=mat.texture_amplitude_um,
                    texture_wavelength_mm=mat.texture_wavelength_mm,
                    texture_value=mat.texture_at(float(cx), float(cy)),
                )
        t = self.time_s
        counts, resp = self.sensor.sample(load, t)
        self._tactile.append(
            TactileSample(
                seq=self._seq,
                t_true_s=t,
                t_device_s=self.tactile_clock.read(t),
                counts=counts,
                x_mm=self._x,
                y_mm=self._y,
                force_n=mean_f,
                friction_n=(float(friction[0]), float(friction[1]), float(friction[2])),
                deflection_mm=w.q / n,
                speed_mm_s=speed,
                material=material,
                response_counts=resp,
            )
        )
        self._seq += 1

    def poll_tactile(self) -> list[TactileSample]:
        """Samples completed since the last call, oldest first."""
        out, self._tactile = self._tactile, []
        return out

    # -- camera -----------------------------------------------------------------------------------
    def _frame_mid(self, index: int) -> float:
        return self._camera_cfg.exposure_s / 2.0 + index / self.config.camera_hz

    def _carriage_at(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        n = len(self._hist_t)
        order = (np.arange(n) + self._steps + 1) % n
        ht, hx, hy = self._hist_t[order], self._hist_x[order], self._hist_y[order]
        return np.interp(t, ht, hx), np.interp(t, ht, hy)

    def _camera_due(self) -> None:
        cam = self._camera
        assert cam is not None  # only called with a camera
        half = self._camera_cfg.exposure_s / 2.0
        while self._frame_mid(self._frame_index) + half <= self.time_s + 1e-12:
            idx = self._frame_index
            self._frame_index += 1
            t_mid = self._frame_mid(idx)
            if self._rng_drop.random() < self.config.camera_drop_prob:
                continue
            tx, ty = self._carriage_at(np.array([t_mid]))
            travel = float(np.hypot(*np.diff(np.stack(self._carriage_at(np.array([t_mid - half, t_mid + half]))), axis=1)[:, 0]))
            m = cam.blur_samples(travel)
            ts = t_mid + (np.arange(m) + 0.5 - m / 2.0) * (2.0 * half / m) if m > 1 else np.array([t_mid])
            px, py = self._carriage_at(ts)
            image = cam.render(np.column_stack([px, py]))
            jitter = self.config.camera_latency_jitter_s * float(self._rng_drop.standard_normal()) if self.config.camera_latency_jitter_s > 0 else 0.0
            deliver = max(t_mid + self.config.camera_latency_s + jitter, t_mid + half)
            self._frames.append(
                CameraFrame(
                    index=idx,
                    t_exposure_true_s=t_mid,
                    t_device_s=self.camera_clock.read(t_mid),
                    t_deliver_s=deliver,
                    image=image,
                    true_x_mm=float(tx[0]),
                    true_y_mm=float(ty[0]),
                )
            )

    def poll_frames(self) -> list[CameraFrame]:
        """Frames whose exposure completed since the last call (only with config.camera);
        dropped frames are skipped (their index is not returned)."""
        out, self._frames = self._frames, []
        return out

    # -- lifetime ---------------------------------------------------------------------------------
    def close(self) -> None:
        """Disconnect the pybullet client (idempotent)."""
        if self._cid >= 0:
            try:
                self._p.disconnect(physicsClientId=self._cid)
            finally:
                self._cid = -1

    def __enter__(self) -> World:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __del__(self) -> None:  # pragma: no cover - best effort
        try:
            self.close()
        except Exception:
            pass
