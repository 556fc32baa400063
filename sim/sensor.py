"""The BioTac-like fingertip: its geometry, its skin contact, and its 19 impedance electrodes.

Geometry (`FingerGeometry`). A hemisphere of radius 7 mm on a cylinder of the same radius (the
BioTac's tip and finger), the long axis at `angle_deg` to the surface, the tip pointing along
`heading_deg` in the scene plane. The sensor frame is the BioTac's (as in
`data/biotac_electrodes.csv`): x along the finger towards the tip, origin at the centre of the
tip hemisphere, z negative on the pad side, y = z x x. At angle 30 deg the normals of the tip
electrodes 7-10 point 0-30 deg from straight down, the way a BioTac is usually presented to a
surface.

Skin contact (`skin_load`). The physics (`sim.world`) gives the rigid contact: where the
undeformed fingertip touches the height map and with what normal force. The skin (about 1 mm of
silicone over about 2 mm of conductive fluid) flattens under that force; the model indents the
fingertip by `delta = F / skin_stiffness_n_mm` into the fine (0.5 mm) height map and spreads the
force over the overlap, pressure proportional to the local overlap (a Winkler layer). The result
is a set of load points on the skin with their forces: one blob on flat acrylic, a line of load
along an edge, two blobs straddling a tape border. The contact state is averaged over the 10 ms
of each sample: mean normal force (from the mount's momentum balance), mean friction, mean
speed, and the footprint at the window's mean pose (or, with `footprint_poses` > 1, the mean of
the footprints at several steps of the window, which smears an edge crossing over the window;
the BioTac itself reads its electrodes one after another within its frame).

Electrodes (`BioTacModel`). Each 100 Hz sample, electrode e (counts, 12 bit) reads

    counts_e = baseline_e + drift_e(t) - pressure_e - shear_e - vibration_e + fluid
               + noise + glitch,  clipped to 0..4095

- pressure_e = A_e (1 - exp(-P_e / P_sat)),  P_e = sum_i F_i exp(-d_ie^2 / (2 sigma^2)):
  the load within a receptive field of sigma = 2.5 mm of the electrode's point on the skin (the
  fluid gap over an electrode thins where the skin is pressed nearby; the field is about the
  skin-plus-fluid thickness). A_e = 1000 counts +- 15 % per electrode (unit-to-unit gain), and
  P_sat = 1.5 N: the BioTac's electrode response is strongly non-linear beyond about 2 N
  (Fishel and Loeb 2012, cited in the paper), a 1-2 N press moving the nearest electrodes by
  several hundred counts.
- shear_e = g_s (-F_t . t_e) exp(-d_e^2 / (2 sigma_s^2)): friction drags the skin, which slides
  over the core and shifts fluid towards the leading side (SynTouch: tangential forces cause a
  distributed pattern of impedance changes in electrodes along the sides). t_e is the
  horizontal part of electrode e's normal, F_t the mean friction force on the tip, d_e the
  distance from the electrode to the load centroid. g_s = 150 counts/N, sigma_s = 4.5 mm.
- vibration_e: the skin's fingerprint ridges sliding over a texture of amplitude a and
  wavelength lambda modulate the load by k_skin a (the skin's stiffness times the texture
  height) at f = v / lambda. The electrodes see that through their local sensitivity:
  vibration_e = dpressure_e/dP * k_skin * a * G(f) * s(x, y) * P_e / F, with G(f) =
  f / (f + 5 Hz) / sqrt(1 + (f / 100 Hz)^2) (no modulation without sliding, since the patch
  averages over many grain periods; a low-pass above ~100 Hz for the fluid's flow to the
  electrodes; the 50-400 Hz band belongs to the BioTac's pressure sensor, which is not
  simulated) and s the material's unit texture field at the load centroid at the sample
  instant (sampled, so aliased, as the real ADC samples). No free gain: leather
  (a = 40 um, lambda = 1.5 mm) at 120 mm/s gives ~10-20 counts rms, acrylic (0.05 um) nothing.
- fluid = 12 counts/N x total force on every electrode: fluid displaced from the contact
  bulges the skin elsewhere.
- baseline_e: uniform in 2400..3300 counts per electrode and unit (rest values of a few
  thousand counts). noise: Gaussian, 10 counts rms (the jitter of a resting BioTac). glitch:
  with probability 0.002 per sample one electrode jumps by 100-200 counts for one sample (the
  rare SPI glitches seen on the rig). drift_e: a warm-up offset w_e (1 - exp(-t / 900 s)),
  w_e ~ N(0, 25 counts), plus a random walk of 0.3 counts/sqrt(s) (thermal drift: the paper
  warms up for an hour and still sees day-to-day variation).

Every parameter is a field of `SensorConfig`; none was chosen to make any exploration strategy
look good. It is not a finite-element BioTac; it responds to what a BioTac responds to: where on
the skin the load is, how large it is, the friction, and sliding over texture. Flat acrylic,
touched always at the same place on the skin, is uninformative; edges, tape borders, leather
grain and leaves are not.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from sim.materials import SimConfigError

# Electrode centres and outward normals in the sensor frame (mm), copied from
# ../shared/data/biotac_electrodes.csv ("approximate published values, as used by the TAMS BioTac
# simulation and biotac_force_net; good to ~0.5 mm"). Rows are electrodes 1..19.
ELECTRODES = np.array(
    [
        [0.993, -4.855, -1.116, 0.196, -0.956, -0.220],
        [-2.700, -3.513, -3.670, 0.0, -0.692, -0.722],
        [-6.200, -3.513, -3.670, 0.0, -0.692, -0.722],
        [-8.000, -4.956, -1.116, 0.0, -0.976, -0.220],
        [-10.500, -3.513, -3.670, 0.0, -0.692, -0.722],
        [-13.400, -4.956, -1.116, 0.0, -0.976, -0.220],
        [4.763, 0.000, -2.330, 0.5, 0.0, -0.866],
        [3.031, -1.950, -3.330, 0.5, 0.0, -0.866],
        [3.031, 1.950, -3.330, 0.5, 0.0, -0.866],
        [1.299, 0.000, -4.330, 0.5, 0.0, -0.866],
        [0.993, 4.855, -1.116, 0.196, 0.956, -0.220],
        [-2.700, 3.513, -3.670, 0.0, 0.692, -0.722],
        [-6.200, 3.513, -3.670, 0.0, 0.692, -0.722],
        [-8.000, 4.956, -1.116, 0.0, 0.976, -0.220],
        [-10.500, 3.513, -3.670, 0.0, 0.692, -0.722],
        [-13.400, 4.956, -1.116, 0.0, 0.976, -0.220],
        [-2.800, 0.000, -5.080, 0.0, 0.0, -1.0],
        [-9.800, 0.000, -5.080, 0.0, 0.0, -1.0],
        [-13.600, 0.000, -5.080, 0.0, 0.0, -1.0],
    ]
)
N_ELECTRODES = 19
COUNTS_MAX = 4095


def _fin(value: float, lo: float, hi: float, name: str) -> None:
    if not (math.isfinite(value) and lo <= value <= hi):
        raise SimConfigError(f"{name}: must be within {lo}..{hi}, got {value}")


@dataclass(frozen=True)
class FingerGeometry:
    """The fingertip's shape and its orientation on the mount (it translates, never rotates)."""

    radius_mm: float = 7.0  # radius of the tip hemisphere and of the finger cylinder
    length_mm: float = 20.0  # cylinder length behind the hemisphere centre
    angle_deg: float = 30.0  # long axis to the surface (0: lying flat, 90: pointing down)
    heading_deg: float = 0.0  # direction the tip points in the scene plane (0: +x)

    def __post_init__(self) -> None:
        _fin(self.radius_mm, 2.0, 20.0, "finger.radius_mm")
        _fin(self.length_mm, self.radius_mm, 100.0, "finger.length_mm")
        _fin(self.angle_deg, 0.0, 90.0, "finger.angle_deg")
        _fin(self.heading_deg, -360.0, 360.0, "finger.heading_deg")

    @cached_property
    def axes(self) -> np.ndarray:
        """Rows: the sensor frame's x, y, z axes in the scene frame."""
        a = math.radians(self.angle_deg)
        h = math.radians(self.heading_deg)
        x = np.array([math.cos(a) * math.cos(h), math.cos(a) * math.sin(h), -math.sin(a)])
        z = np.array([math.sin(a) * math.cos(h), math.sin(a) * math.sin(h), math.cos(a)])
        y = np.cross(z, x)
        return np.stack([x, y, z])

    def to_sensor(self, v_scene: np.ndarray) -> np.ndarray:
        """Vectors (..., 3) from the scene frame to the sensor frame."""
        return np.asarray(v_scene) @ self.axes.T

    def to_scene(self, v_sensor: np.ndarray) -> np.ndarray:
        return np.asarray(v_sensor) @ self.axes

    def lower_surface(self, dx: np.ndarray | float, dy: np.ndarray | float) -> np.ndarray:
        """Height (mm) of the fingertip's lowest surface point above scene offset (dx, dy) from
        the hemisphere centre, relative to that centre (-radius straight below it); +inf where
        the fingertip does not cover the offset."""
        r = self.radius_mm
        dx = np.asarray(dx, dtype=float)
        dy = np.asarray(dy, dtype=float)
        rho2 = dx * dx + dy * dy
        out = np.where(rho2 <= r * r, -np.sqrt(np.maximum(r * r - rho2, 0.0)), np.inf)
        ux, uy, uz = -self.axes[0]  # along the cylinder, away from the tip
        a = 1.0 - uz * uz
        if a > 1e-9:
            t0 = dx * ux + dy * uy
            b = -2.0 * t0 * uz
            c = rho2 - t0 * t0 - r * r
            disc = b * b - 4.0 * a * c
            ok = disc >= 0
            z_lo = (-b - np.sqrt(np.where(ok, disc, 0.0))) / (2.0 * a)
            t = t0 + z_lo * uz
            ok &= (t >= 0.0) & (t <= self.length_mm)
            out = np.where(ok, np.minimum(out, z_lo), out)
            if uz > 1e-9:  # the end disc, where the lowest line leaves the cylinder
                z_end = (self.length_mm - t0) / uz
                radial2 = rho2 + z_end * z_end - self.length_mm**2
                out = np.where(radial2 <= r * r, np.minimum(out, z_end), out)
        return out

    def element(self, cell_mm: float, max_rise_mm: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Grid offsets (rows, cols) and lower-surface heights where the fingertip's underside is
        within `max_rise_mm` of its lowest point: the structuring element of the contact."""
        reach = self.radius_mm + self.length_mm
        n = math.ceil(reach / cell_mm) + 1
        offs = np.arange(-n, n + 1)
        di, dj = np.meshgrid(offs, offs, indexing="ij")
        dz = self.lower_surface(dj * cell_mm, di * cell_mm)
        keep = dz <= -self.radius_mm + max_rise_mm
        return di[keep], dj[keep], dz[keep]

    @cached_property
    def electrode_skin(self) -> np.ndarray:
        """(19, 3) electrode points moved along their normals onto the outer skin (sensor frame)."""
        r = self.radius_mm
        out = np.empty((N_ELECTRODES, 3))
        for k, (px, py, pz, nx, ny, nz) in enumerate(ELECTRODES):
            p = np.array([px, py, pz])
            n = np.array([nx, ny, nz]) / math.sqrt(nx * nx + ny * ny + nz * nz)
            # sphere |p + s n| = r
            b = float(p @ n)
            s_sph = -b + math.sqrt(max(b * b - (p @ p - r * r), 0.0))
            q = p + s_sph * n
            if q[0] < 0.0:  # on the cylinder: (y + s ny)^2 + (z + s nz)^2 = r^2
                a2 = n[1] * n[1] + n[2] * n[2]
                b2 = py * n[1] + pz * n[2]
                c2 = py * py + pz * pz - r * r
                s_cyl = (-b2 + math.sqrt(max(b2 * b2 - a2 * c2, 0.0))) / a2
                q = p + s_cyl * n
            out[k] = q
        return out

    @cached_property
    def electrode_normals_scene(self) -> np.ndarray:
        n = ELECTRODES[:, 3:] / np.linalg.norm(ELECTRODES[:, 3:], axis=1, keepdims=True)
        return self.to_scene(n)


@dataclass(frozen=True)
class SensorConfig:
    """Parameters of the electrode model (see the module docstring for the reasons)."""

    skin_stiffness_n_mm: float = 1.5  # skin + fluid flattening under load (N/mm)
    receptive_sigma_mm: float = 2.5  # electrode receptive field (mm)
    sensitivity_counts: float = 1000.0  # A_e: count change at saturation
    sensitivity_spread: float = 0.15  # unit-to-unit relative spread of A_e
    saturation_n: float = 1.5  # P_sat (N)
    shear_counts_per_n: float = 150.0  # g_s
    shear_sigma_mm: float = 4.5  # sigma_s (mm)
    fluid_counts_per_n: float = 12.0  # global fluid-displacement term
    vibration_gain: float = 1.0  # multiplies the derived texture vibration (1: as derived)
    vibration_f_lo_hz: float = 5.0
    vibration_f_hi_hz: float = 100.0
    baseline_counts: tuple[float, float] = (2400.0, 3300.0)  # range of rest values
    noise_counts: float = 10.0  # Gaussian noise, rms
    glitch_prob: float = 0.002  # probability per sample of a one-sample glitch
    glitch_counts: tuple[float, float] = (100.0, 200.0)  # glitch size range (either sign)
    warmup_counts: float = 25.0  # rms of the per-electrode warm-up offset
    warmup_tau_s: float = 900.0  # warm-up time constant (s)
    drift_walk_counts: float = 0.3  # random-walk drift (counts / sqrt(s))
    contact_threshold_n: float = 0.02  # below this normal force the tip is not in contact
    footprint_poses: int = 1  # 1: the footprint of the window's mean pose; n > 1: the mean of
    #                           the footprints of n steps spread over the window

    def __post_init__(self) -> None:
        _fin(self.skin_stiffness_n_mm, 0.05, 100.0, "sensor.skin_stiffness_n_mm")
        _fin(self.receptive_sigma_mm, 0.2, 20.0, "sensor.receptive_sigma_mm")
        _fin(self.sensitivity_counts, 0.0, 4095.0, "sensor.sensitivity_counts")
        _fin(self.sensitivity_spread, 0.0, 0.9, "sensor.sensitivity_spread")
        _fin(self.saturation_n, 0.01, 100.0, "sensor.saturation_n")
        _fin(self.shear_counts_per_n, 0.0, 4095.0, "sensor.shear_counts_per_n")
        _fin(self.shear_sigma_mm, 0.2, 50.0, "sensor.shear_sigma_mm")
        _fin(self.fluid_counts_per_n, -1000.0, 1000.0, "sensor.fluid_counts_per_n")
        _fin(self.vibration_gain, 0.0, 100.0, "sensor.vibration_gain")
        _fin(self.vibration_f_lo_hz, 0.0, 1000.0, "sensor.vibration_f_lo_hz")
        _fin(self.vibration_f_hi_hz, 1.0, 1e5, "sensor.vibration_f_hi_hz")
        lo, hi = self.baseline_counts
        if not (0.0 <= lo <= hi <= COUNTS_MAX):
            raise SimConfigError(f"sensor.baseline_counts: need 0 <= lo <= hi <= 4095, got {self.baseline_counts}")
        _fin(self.noise_counts, 0.0, 1000.0, "sensor.noise_counts")
        _fin(self.glitch_prob, 0.0, 1.0, "sensor.glitch_prob")
        glo, ghi = self.glitch_counts
        if not (0.0 <= glo <= ghi <= COUNTS_MAX):
            raise SimConfigError(f"sensor.glitch_counts: need 0 <= lo <= hi, got {self.glitch_counts}")
        _fin(self.warmup_counts, 0.0, 4095.0, "sensor.warmup_counts")
        _fin(self.warmup_tau_s, 1e-3, 1e7, "sensor.warmup_tau_s")
        _fin(self.drift_walk_counts, 0.0, 1000.0, "sensor.drift_walk_counts")
        _fin(self.contact_threshold_n, 0.0, 10.0, "sensor.contact_threshold_n")
        if not (isinstance(self.footprint_poses, int) and 1 <= self.footprint_poses <= 100):
            raise SimConfigError(f"sensor.footprint_poses: must be an integer in 1..100, got {self.footprint_poses!r}")


@dataclass
class SkinLoad:
    """The contact of one sample window: load points on the skin and the mean forces."""

    points: np.ndarray  # (M, 3) load points, sensor frame (mm)
    forces: np.ndarray  # (M,) time-averaged normal load at each point (N)
    normal_n: float  # mean total normal force (N)
    friction_n: np.ndarray  # (3,) mean friction force on the tip, scene frame (N)
    speed_mm_s: float  # mean sliding speed of the carriage (mm/s)
    centroid_xy_mm: tuple[float, float]  # load centroid in the scene frame (mm)
    texture_amplitude_um: float = 0.0  # of the material under the centroid
    texture_wavelength_mm: float = 1.0
    texture_value: float = 0.0  # unit texture field at the centroid

    @staticmethod
    def empty(speed_mm_s: float = 0.0) -> SkinLoad:
        return SkinLoad(np.zeros((0, 3)), np.zeros(0), 0.0, np.zeros(3), speed_mm_s, (math.nan, math.nan))


class FootprintGrid:
    """The height map prepared for fast footprints: padded (so no index leaves it), flattened,
    with the fingertip's structuring element as flat offsets and, per offset, the underside's
    height with its first and second derivatives, so that `skin_load` evaluates the underside
    at a pose's sub-cell offset by a second-order Taylor step (error below 0.01 mm where the
    skin can touch) instead of the exact, slower geometry."""

    def __init__(self, geometry: FingerGeometry, height_mm: np.ndarray, origin_mm: tuple[float, float], cell_mm: float, element: tuple[np.ndarray, np.ndarray, np.ndarray]) -> None:
        di, dj, dz = element
        ny, nx = height_mm.shape
        pad = int(max(np.abs(di).max(initial=0), np.abs(dj).max(initial=0))) + 1
        hp = np.full((ny + 2 * pad, nx + 2 * pad), float(height_mm.min()) - 1000.0)
        hp[pad : pad + ny, pad : pad + nx] = height_mm
        self.geometry = geometry
        self.heights = hp.ravel()
        self.shape = (ny, nx)
        self.stride = nx + 2 * pad
        self.pad = pad
        self.origin_mm = origin_mm
        self.cell_mm = cell_mm
        self.di, self.dj, self.dz = di, dj, dz
        self.offsets = di * self.stride + dj
        h = 0.02
        ox, oy = dj * cell_mm, di * cell_mm

        def ls(ax: float, ay: float) -> np.ndarray:
            return geometry.lower_surface(ox + ax, oy + ay)

        with np.errstate(invalid="ignore"):
            c0 = ls(0, 0)
            gx = (ls(h, 0) - ls(-h, 0)) / (2 * h)
            gy = (ls(0, h) - ls(0, -h)) / (2 * h)
            hxx = (ls(h, 0) - 2 * c0 + ls(-h, 0)) / (h * h)
            hyy = (ls(0, h) - 2 * c0 + ls(0, -h)) / (h * h)
            hxy = (ls(h, h) - ls(h, -h) - ls(-h, h) + ls(-h, -h)) / (4 * h * h)
        ok = np.isfinite(gx) & np.isfinite(gy) & np.isfinite(hxx) & np.isfinite(hyy) & np.isfinite(hxy)
        self.gx, self.gy = np.where(ok, gx, 0.0), np.where(ok, gy, 0.0)
        self.hxx, self.hyy, self.hxy = (np.where(ok, v, 0.0) for v in (hxx, hyy, hxy))
        # Taylor coefficients as one matrix: underside(e) = [1, ex, ey, ex^2/2, ey^2/2, ex ey] @ taylor
        self.taylor = np.stack([dz, self.gx, self.gy, self.hxx, self.hyy, self.hxy])
        self.dx_cells = dj * cell_mm
        self.dy_cells = di * cell_mm


def skin_load(
    grid: FootprintGrid,
    skin_stiffness_n_mm: float,
    poses_mm: np.ndarray,
    forces_n: np.ndarray,
    contact_gap_mm: float = 0.05,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Spread the rigid contact forces of several poses over the indented skin.

    poses_mm: (K, 3) hemisphere centres (scene frame), forces_n: (K,) normal forces. Each pose's
    force is spread over the cells where the fingertip, lowered by `F / skin_stiffness`, overlaps
    the height map, in proportion to the overlap (a Winkler layer). A pose whose closest approach
    to the height map exceeds `contact_gap_mm` is not touching and carries no load. Returns the
    load points relative to the centre (scene-frame offsets, (M, 3)), their loads averaged over
    the K poses (M,), and their scene xy positions (M, 2)."""
    poses = np.asarray(poses_mm, dtype=float)
    forces = np.asarray(forces_n, dtype=float)
    keep = forces > 0
    poses, forces = poses[keep], forces[keep]
    k_poses = len(forces_n)
    n_pose = len(forces)
    if n_pose == 0:
        return np.zeros((0, 3)), np.zeros(0), np.zeros((0, 2))
    cell = grid.cell_mm
    fi = (poses[:, 1] - grid.origin_mm[1]) / cell
    fj = (poses[:, 0] - grid.origin_mm[0]) / cell
    i0 = np.floor(fi).astype(int)
    j0 = np.floor(fj).astype(int)
    base = (i0 + grid.pad) * grid.stride + (j0 + grid.pad)
    # the underside at each pose's sub-cell offset e (cell centre minus pose), second order
    ex = (j0 + 0.5 - fj) * cell
    ey = (i0 + 0.5 - fi) * cell
    basis = np.stack([np.ones_like(ex), ex, ey, 0.5 * ex * ex, 0.5 * ey * ey, ex * ey], axis=1)
    dz_all = basis @ grid.taylor  # (K, E)
    delta = forces / skin_stiffness_n_mm
    if n_pose == 1:  # the common case, without the per-pose bookkeeping
        flat = base[0] + grid.offsets
        gap1 = poses[0, 2] + dz_all[0] - grid.heights[flat]
        gmin1 = gap1.min()
        if gmin1 > contact_gap_mm:
            return np.zeros((0, 3)), np.zeros(0), np.zeros((0, 2))
        over1 = delta[0] - (gap1 - gmin1)
        idx = np.flatnonzero(over1 > 0)
        w1 = over1[idx]
        pts = np.empty((len(idx), 3))
        pts[:, 0] = grid.dx_cells[idx] + ex[0]
        pts[:, 1] = grid.dy_cells[idx] + ey[0]
        pts[:, 2] = dz_all[0, idx]
        xys = pts[:, :2] + poses[0, :2]
        return pts, forces[0] * w1 / w1.sum() / k_poses, xys
    flat = base[:, None] + grid.offsets[None, :]
    gap_all = poses[:, 2:3] + dz_all - grid.heights[flat]
    cand = gap_all - gap_all.min(axis=1, keepdims=True) < delta[:, None]
    kk, ee = np.nonzero(cand)
    dx = grid.dx_cells[ee] + ex[kk]
    dy = grid.dy_cells[ee] + ey[kk]
    xc = poses[kk, 0] + dx
    yc = poses[kk, 1] + dy
    dz = dz_all[kk, ee]
    gap = gap_all[kk, ee]
    # kk is sorted (row-major nonzero): per-pose minima by reduceat over the pose boundaries
    counts = np.bincount(kk, minlength=n_pose)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    gmin = np.full(n_pose, np.inf)
    has = counts > 0
    gmin[has] = np.minimum.reduceat(gap, starts[has])
    over = delta[kk] - (gap - gmin[kk])
    sel = (over > 0) & (gmin[kk] <= contact_gap_mm)
    kk, w = kk[sel], over[sel]
    total = np.bincount(kk, weights=w, minlength=n_pose)
    loads = forces[kk] * w / total[kk] / k_poses
    pts = np.empty((len(w), 3))
    pts[:, 0], pts[:, 1], pts[:, 2] = dx[sel], dy[sel], dz[sel]
    xys = np.empty((len(w), 2))
    xys[:, 0], xys[:, 1] = xc[sel], yc[sel]
    return pts, loads, xys


class BioTacModel:
    """The 19 electrode readings of one simulated BioTac unit (see the module docstring)."""

    def __init__(self, config: SensorConfig, geometry: FingerGeometry, rng: np.random.Generator) -> None:
        self.config = config
        self.geometry = geometry
        self._rng = rng
        c = config
        self.baseline = rng.uniform(c.baseline_counts[0], c.baseline_counts[1], N_ELECTRODES)
        self.gain = c.sensitivity_counts * np.clip(1.0 + c.sensitivity_spread * rng.standard_normal(N_ELECTRODES), 0.1, None)
        self.warmup = c.warmup_counts * rng.standard_normal(N_ELECTRODES)
        self._walk = np.zeros(N_ELECTRODES)
        self._t_last = 0.0
        self._skin = geometry.electrode_skin
        self._skin2 = (self._skin**2).sum(axis=1)
        tn = geometry.electrode_normals_scene.copy()
        tn[:, 2] = 0.0
        self._tangent = tn  # horizontal part of each electrode normal, scene frame

    def reseed_noise(self, rng: np.random.Generator) -> None:
        """Draw the noise, glitches and drift walk from `rng` from now on (the unit stays)."""
        self._rng = rng

    def drift(self, t_s: float) -> np.ndarray:
        """Advance the thermal drift to `t_s` and return it (counts per electrode)."""
        c = self.config
        dt = max(t_s - self._t_last, 0.0)
        if c.drift_walk_counts > 0 and dt > 0:
            self._walk += c.drift_walk_counts * math.sqrt(dt) * self._rng.standard_normal(N_ELECTRODES)
        self._t_last = max(t_s, self._t_last)
        return self.warmup * (1.0 - math.exp(-t_s / c.warmup_tau_s)) + self._walk

    def electrode_load(self, load: SkinLoad) -> np.ndarray:
        """P_e (N): the load within each electrode's receptive field."""
        if len(load.forces) == 0:
            return np.zeros(N_ELECTRODES)
        pts = load.points
        d2 = self._skin2[:, None] + (pts * pts).sum(axis=1)[None, :] - 2.0 * (self._skin @ pts.T)
        w = np.exp((d2 * (-0.5 / self.config.receptive_sigma_mm**2)).astype(np.float32))
        return (w @ load.forces.astype(np.float32)).astype(np.float64)

    def response(self, load: SkinLoad) -> np.ndarray:
        """The noiseless, drift-free change of each electrode (counts; positive = counts drop)."""
        c = self.config
        out = np.zeros(N_ELECTRODES)
        if load.normal_n <= c.contact_threshold_n or len(load.forces) == 0:
            return out
        p = self.electrode_load(load)
        sat = np.exp(-p / c.saturation_n)
        out += self.gain * (1.0 - sat)
        centroid = (load.points * load.forces[:, None]).sum(axis=0) / load.forces.sum()
        d2 = ((self._skin - centroid) ** 2).sum(axis=1)
        shear_w = np.exp(-d2 / (2.0 * c.shear_sigma_mm**2))
        out += c.shear_counts_per_n * (-(self._tangent @ load.friction_n)) * shear_w
        if load.texture_amplitude_um > 0 and load.speed_mm_s > 0 and c.vibration_gain > 0:
            f = load.speed_mm_s / load.texture_wavelength_mm
            band = f / (f + c.vibration_f_lo_hz) / math.sqrt(1.0 + (f / c.vibration_f_hi_hz) ** 2)
            dforce = c.skin_stiffness_n_mm * load.texture_amplitude_um * 1e-3 * band * load.texture_value
            slope = self.gain / c.saturation_n * sat
            out += c.vibration_gain * slope * dforce * p / load.normal_n
        out -= c.fluid_counts_per_n * load.normal_n
        return out

    def sample(self, load: SkinLoad, t_s: float) -> tuple[np.ndarray, np.ndarray]:
        """One reading at true time `t_s`: (counts int64 (19,), noiseless response (19,))."""
        c = self.config
        resp = self.response(load)
        value = self.baseline + self.drift(t_s) - resp
        if c.noise_counts > 0:
            value = value + c.noise_counts * self._rng.standard_normal(N_ELECTRODES)
        if c.glitch_prob > 0 and self._rng.random() < c.glitch_prob:
            k = int(self._rng.integers(N_ELECTRODES))
            value[k] += self._rng.choice((-1.0, 1.0)) * self._rng.uniform(*c.glitch_counts)
        counts = np.clip(np.rint(value), 0, COUNTS_MAX).astype(np.int64)
        return counts, resp
