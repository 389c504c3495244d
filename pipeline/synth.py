"""Synthetic inspection clips with exact ground truth: a vehicle crossing a lab bridge, filmed hand-held.

The scene is planar: the bridge plane Z = 0 in world millimetres, X along the span (0 = left support,
L = right support), **Y downward** (so a deflection is positive); the camera looks at it from
``distance_mm`` along +Z. In it: the deck (a band ``deck_depth_px`` deep under the road line Y = 0, which
deflects with the simulated w(X, t)), seven bridge markers p1..p7 at X = L/8 … 7L/8 on the deck face,
two abutments with four fixed reference markers s1..s4, and a vehicle (body and two wheels, ``rear`` and
``front``) driving on the road line. Behind it, a far textured plane at Z = ``FAR_PLANE_MM`` (its own
homography per frame, with parallax) gives a tracker background corners.

Each frame is rendered in the ideal pinhole image (warpPerspective of the background, fillPoly with
sub-pixel ``shift`` for outlines, a remap for the deflected deck), then optionally lens-distorted with one
remap map computed per clip; the markers are drawn last, analytically, at their exact distorted centres,
so the truth holds to numerical precision. Pixels follow OpenCV's convention: (0, 0) is the centre of the
top-left pixel. Frames are encoded one at a time (H.264, yuv420p) with integer presentation times in a
1/90000 s time base; all truth is evaluated at exactly those times.

``truth.csv`` has one row per frame: ``t_s``; ``<id>_dx_mm, <id>_dy_mm`` per bridge point (world mm
relative to frame 0, Y down; dx is 0: the markers move vertically only); ``<id>_x_px, <id>_y_px`` per
point, bridge and reference (exact centres in the delivered, distorted image); ``x_mm, speed_mm_s``
(vehicle: midpoint of its wheels along X); ``<wheel>_x_mm, <wheel>_y_mm`` per wheel (wheel centre, world
mm); ``<wheel>_box_{x,y,w,h}_px`` per wheel (the axis-aligned bounding box of the tyre's image: top-left
corner, width, height; not clipped to the frame, which the vehicle enters and leaves).
"""

from __future__ import annotations

import csv
import json
import math
from collections import deque
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field, fields, replace
from fractions import Fraction
from pathlib import Path
from typing import Any, NamedTuple

import av
import cv2
import numpy as np
from scipy.special import erfc

from .errors import InputError
from .vbi_model import BridgeParams, Crossing, VehicleParams, simulate_crossing

TIME_BASE = Fraction(1, 90000)
"""Time base of the encoded stream, s per tick."""

BRIDGE_IDS = tuple(f"p{i}" for i in range(1, 8))
REFERENCE_IDS = ("s1", "s2", "s3", "s4")
WHEEL_IDS = ("rear", "front")

WHEEL_RADIUS_MM = 65.0
FRAME_MARGIN_MM = 500.0
"""The base view frames X from −margin to L + margin."""
FAR_PLANE_MM = 7000.0
"""Depth of the background plane behind the bridge plane, mm."""
ABUTMENT_WALL_MM = 450.0
"""Width of each abutment wall (X), mm."""

_DOT_EDGE_PX = 0.4  # std of the Gaussian edge of a rendered dot (optics blur), px
_DOT_BGR = np.array([32.0, 30.0, 30.0])
_DECK_BGR = (186, 189, 191)
_CONCRETE_BGR = (164, 168, 171)
_NOISE_PAD = 32


def reference_world_mm(span_mm: float) -> np.ndarray:
    """World positions (mm) of s1..s4: two per abutment, non-collinear; shape (4, 2)."""
    return np.array([[-100.0, 150.0], [-100.0, 500.0], [span_mm + 100.0, 150.0], [span_mm + 100.0, 500.0]])


@dataclass(frozen=True)
class CameraMotion:
    """Hand-held camera motion, as rotations about the camera's axes and a translation of its centre.

    At the default framing fx ≈ 0.71·width, so 1 mrad of yaw or pitch moves the image by ≈ 1.37 px at
    1920 px width (and twice that at 3840). All motions are zero at t = 0 (frame 0 has the base pose).

    Parameters
    ----------
    drift_rot_mrad : peak slow rotation (pitch and yaw, each), mrad.
    drift_roll_mrad : peak slow roll, mrad.
    drift_trans_mm : peak slow translation of the camera centre (X, Y; Z half of it), mm.
    drift_band_hz : frequency band of the drift, Hz.
    tremor_rot_mrad : RMS of the tremor in pitch and yaw (each), mrad.
    tremor_roll_mrad : RMS of the tremor in roll, mrad.
    tremor_trans_mm : RMS of the tremor's translation (each axis), mm.
    tremor_band_hz : band of the tremor (flat spectrum), Hz.
    jerks : number of sudden jerks (smooth rotation steps of ``jerk_duration_s``, alternating in sign).
    jerk_rot_mrad : range of the jerks' amplitudes, mrad.
    jerk_duration_s : duration of each jerk (raised-cosine step), s.
    dolly_mm : the camera walks this far toward the bridge along its base optical axis over the clip
        (raised-cosine ramp from 0 at t = 0 to the full distance at ``duration_s``), mm; the image scale
        grows by about ``distance_mm / (distance_mm − dolly_mm)``. 0 (default) for none.
    """

    drift_rot_mrad: float = 0.0
    drift_roll_mrad: float = 0.0
    drift_trans_mm: float = 0.0
    drift_band_hz: tuple[float, float] = (0.05, 0.4)
    tremor_rot_mrad: float = 0.0
    tremor_roll_mrad: float = 0.0
    tremor_trans_mm: float = 0.0
    tremor_band_hz: tuple[float, float] = (2.0, 12.0)
    jerks: int = 0
    jerk_rot_mrad: tuple[float, float] = (6.0, 9.0)
    jerk_duration_s: float = 0.03
    dolly_mm: float = 0.0


@dataclass(frozen=True)
class SynthConfig:
    """Everything that defines one synthetic clip; deterministic for ``seed``.

    Parameters
    ----------
    scenario : name, for the record (see :data:`SCENARIOS`).
    width, height : frame size, px (even). fps : nominal frame rate, Hz. duration_s : clip length, s.
    bridge, vehicle : the simulated vehicle–bridge system (:mod:`pipeline.vbi_model`).
    motion : hand-held camera motion.
    distortion : OpenCV pinhole distortion (k1, k2, p1, p2, k3) of the delivered image.
    frame_jitter : relative std of the frame interval (variable frame rate), 0 for constant.
    drop_prob : probability that a frame is dropped (its interval is added to the next).
    distance_mm : camera distance to the span's centre along the optical axis, mm.
    yaw_deg, pitch_deg, roll_deg : base orientation of the camera (obliquity), degrees.
    noise_sigma : sensor noise std, DN (8-bit).
    marker_diameter_px : rendered diameter of the markers at the base view's scale, px.
    deck_depth_px : depth of the deck's side face at the base view's scale, px (≈ 40 mm at 1080p): a thin
        girder like seed 000's 12 mm plate, one marker high, so that a tracker's window larger than the
        PFP's 5×5 (or a coarse pyramid level) reaches past the deck into the background.
    crf, preset, x264_params : libx264 quality, speed and extra options (the default turns off
        macroblock-tree and adaptive quantisation so that fine detail keeps its quality everywhere).
    """

    scenario: str = "static"
    width: int = 1920
    height: int = 1080
    fps: float = 60.0
    duration_s: float = 6.0
    seed: int = 0
    bridge: BridgeParams = field(default_factory=BridgeParams)
    vehicle: VehicleParams = field(default_factory=VehicleParams)
    motion: CameraMotion = field(default_factory=CameraMotion)
    distortion: tuple[float, float, float, float, float] = (0.0, 0.0, 0.0, 0.0, 0.0)
    frame_jitter: float = 0.0
    drop_prob: float = 0.0
    distance_mm: float = 3000.0
    yaw_deg: float = 10.0
    pitch_deg: float = -4.0
    roll_deg: float = 0.8
    noise_sigma: float = 2.0
    marker_diameter_px: float = 3.0
    deck_depth_px: float = 17.0
    crf: int = 17
    preset: str = "superfast"
    x264_params: str = "mbtree=0:aq-mode=0"

    def __post_init__(self) -> None:
        if self.width < 64 or self.height < 64 or self.width % 2 or self.height % 2:
            raise InputError(f"width and height must be even and ≥ 64 px, got {self.width}×{self.height}")
        if not 1.0 <= self.fps <= 1000.0:
            raise InputError(f"fps must be in [1, 1000], got {self.fps}")
        if not self.duration_s * self.fps >= 2:
            raise InputError(
                f"duration_s must hold at least 2 frames, got {self.duration_s} s at {self.fps} fps"
            )
        if self.seed < 0:
            raise InputError(f"seed must be ≥ 0, got {self.seed}")
        if len(self.distortion) != 5:
            raise InputError(f"distortion must be (k1, k2, p1, p2, k3), got {self.distortion}")
        if not 0 <= self.frame_jitter <= 0.3:
            raise InputError(f"frame_jitter must be in [0, 0.3], got {self.frame_jitter}")
        if not 0 <= self.drop_prob < 0.5:
            raise InputError(f"drop_prob must be in [0, 0.5), got {self.drop_prob}")
        if not 500 <= self.distance_mm <= 50000:
            raise InputError(f"distance_mm must be in [500, 50000], got {self.distance_mm}")
        if not abs(self.motion.dolly_mm) <= 0.8 * self.distance_mm:
            raise InputError(f"motion.dolly_mm must be within ±0.8·distance_mm, got {self.motion.dolly_mm}")
        if max(abs(self.yaw_deg), abs(self.pitch_deg), abs(self.roll_deg)) > 30:
            raise InputError("yaw_deg, pitch_deg and roll_deg must be within ±30°")
        if self.noise_sigma < 0:
            raise InputError(f"noise_sigma must be ≥ 0, got {self.noise_sigma}")
        if not 1.0 <= self.marker_diameter_px <= 12.0:
            raise InputError(f"marker_diameter_px must be in [1, 12], got {self.marker_diameter_px}")
        if not 0 <= self.crf <= 51:
            raise InputError(f"crf must be in [0, 51], got {self.crf}")


_HANDHELD = CameraMotion(
    drift_rot_mrad=14.0,
    drift_roll_mrad=4.0,
    drift_trans_mm=15.0,
    tremor_rot_mrad=0.75,
    tremor_roll_mrad=0.4,
    tremor_trans_mm=0.3,
)

SCENARIOS: dict[str, dict[str, Any]] = {
    "static": {},
    "handheld": {"motion": _HANDHELD},
    "handheld_hard": {"motion": replace(_HANDHELD, jerks=5)},
    "lens": {"motion": _HANDHELD, "distortion": (-0.2, 0.05, 5e-4, -3e-4, 0.0)},
    "vfr": {"motion": _HANDHELD, "frame_jitter": 0.08, "drop_prob": 0.03},
}
"""Scenario name → overrides of :class:`SynthConfig`'s defaults."""

_NESTED = {"bridge": BridgeParams, "vehicle": VehicleParams, "motion": CameraMotion}


def scenario_config(name: str, **overrides: Any) -> SynthConfig:
    """The configuration of scenario ``name`` with ``overrides`` (any :class:`SynthConfig` field).

    ``bridge``, ``vehicle`` and ``motion`` may be given as dicts of the fields to change.
    """
    if name not in SCENARIOS:
        raise InputError(f"unknown scenario {name!r}; choose one of {', '.join(SCENARIOS)}")
    known = {f.name for f in fields(SynthConfig)} - {"scenario"}
    unknown = sorted(set(overrides) - known)
    if unknown:
        raise InputError(f"unknown synth option(s) {', '.join(unknown)}; known: {', '.join(sorted(known))}")
    values = {**SCENARIOS[name], **overrides}
    for key, cls in _NESTED.items():
        if isinstance(values.get(key), dict):
            base = SCENARIOS[name].get(key, cls())
            try:
                values[key] = replace(base, **values[key])
            except TypeError as exc:
                raise InputError(f"{key}: {exc}") from None
    try:
        return SynthConfig(scenario=name, **values)
    except TypeError as exc:
        raise InputError(f"synth options: {exc}") from None


def frame_times(config: SynthConfig) -> tuple[np.ndarray, np.ndarray]:
    """Presentation times of the frames: integer ticks of :data:`TIME_BASE` and seconds (= ticks/90000).

    Constant frame rate unless ``frame_jitter``/``drop_prob`` (a phone's variable frame rate, with
    occasional dropped frames). The first frame is at 0; every time is < ``duration_s``.
    """
    tick = 1.0 / float(TIME_BASE)
    dt = 1.0 / config.fps
    n_max = math.ceil(config.duration_s * config.fps) + 1
    if config.frame_jitter == 0 and config.drop_prob == 0:
        pts = np.rint(np.arange(n_max) * dt * tick).astype(np.int64)
    else:
        rng = np.random.default_rng(np.random.SeedSequence([config.seed, 11]))
        jitter = np.clip(rng.standard_normal(n_max), -2.5, 2.5) * config.frame_jitter
        drops = rng.random(n_max) < config.drop_prob
        intervals = dt * (1.0 + jitter + drops)
        pts = np.rint(np.concatenate([[0.0], np.cumsum(intervals[:-1])]) * tick).astype(np.int64)
    pts = pts[pts < config.duration_s * tick]
    return pts, pts / tick


def _multisine(rng: np.random.Generator, band: tuple[float, float], n_lines: int, n_dof: int):
    """Random frequencies (Hz), phases and unit weights of ``n_dof`` independent multisines."""
    f = rng.uniform(band[0], band[1], size=(n_dof, n_lines))
    ph = rng.uniform(0, 2 * np.pi, size=(n_dof, n_lines))
    w = rng.uniform(0.5, 1.0, size=(n_dof, n_lines))
    return f, ph, w


def _eval_multisine(t: np.ndarray, f: np.ndarray, ph: np.ndarray, a: np.ndarray) -> np.ndarray:
    """Σ a·sin(2πft + φ) per degree of freedom; shape (len(t), n_dof)."""
    return np.einsum("dk,tdk->td", a, np.sin(2 * np.pi * f[None] * t[:, None, None] + ph[None]))


class _Motion:
    """The camera's motion as a function of time: 3 small rotations (rad, about the camera's x, y, z
    axes: pitch, yaw, roll) and 3 translations of its centre (world mm), zero at t = 0."""

    def __init__(self, m: CameraMotion, duration_s: float, rng: np.random.Generator):
        self.drift = _multisine(rng, m.drift_band_hz, 3, 6)
        self.tremor = _multisine(rng, m.tremor_band_hz, 40, 6)
        peak = np.array(
            [
                m.drift_rot_mrad * 1e-3,
                m.drift_rot_mrad * 1e-3,
                m.drift_roll_mrad * 1e-3,
                m.drift_trans_mm,
                m.drift_trans_mm,
                0.5 * m.drift_trans_mm,
            ]
        )
        w = self.drift[2]
        self.drift_amp = w / w.sum(axis=1, keepdims=True) * peak[:, None]
        rms = np.array(
            [
                m.tremor_rot_mrad * 1e-3,
                m.tremor_rot_mrad * 1e-3,
                m.tremor_roll_mrad * 1e-3,
                m.tremor_trans_mm,
                m.tremor_trans_mm,
                m.tremor_trans_mm,
            ]
        )
        w = self.tremor[2]
        self.tremor_amp = w / np.sqrt(0.5 * (w**2).sum(axis=1, keepdims=True)) * rms[:, None]
        self.jerk_t = np.zeros(0)
        self.jerk_vec = np.zeros((0, 2))
        self.jerk_dur = max(m.jerk_duration_s, 1e-3)
        if m.jerks > 0:
            slots = np.linspace(0.1, 0.95, m.jerks + 1) * duration_s
            self.jerk_t = slots[:-1] + rng.uniform(0.1, 0.9, m.jerks) * np.diff(slots)
            amp = rng.uniform(*m.jerk_rot_mrad, m.jerks) * 1e-3 * np.where(np.arange(m.jerks) % 2, -1, 1)
            ang = rng.uniform(0, 2 * np.pi, m.jerks)
            self.jerk_vec = amp[:, None] * np.c_[np.sin(ang), np.cos(ang)]

    def _raw(self, t: np.ndarray) -> np.ndarray:
        out = _eval_multisine(t, self.drift[0], self.drift[1], self.drift_amp)
        out += _eval_multisine(t, self.tremor[0], self.tremor[1], self.tremor_amp)
        if self.jerk_t.size:
            u = np.clip((t[:, None] - self.jerk_t[None]) / self.jerk_dur, 0.0, 1.0)
            out[:, :2] += (0.5 - 0.5 * np.cos(np.pi * u)) @ self.jerk_vec
        return out

    def __call__(self, t_s: np.ndarray) -> np.ndarray:
        """Shape (len(t), 6): rotation vector (rad) in camera axes, then camera-centre offset (mm)."""
        t = np.atleast_1d(np.asarray(t_s, dtype=float))
        return self._raw(t) - self._raw(np.zeros(1))


def _rot(rx: float, ry: float, rz: float) -> np.ndarray:
    """R = Rz(rz)·Rx(rx)·Ry(ry) (rad)."""
    cx, sx, cy, sy, cz, sz = (
        math.cos(rx),
        math.sin(rx),
        math.cos(ry),
        math.sin(ry),
        math.cos(rz),
        math.sin(rz),
    )
    Rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    Ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    Rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return Rz @ Rx @ Ry


def _apply_h(H: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Homographies (..., 3, 3) applied to points (..., n, 2) → (..., n, 2)."""
    p = pts @ np.swapaxes(H[..., :, :2], -1, -2) + H[..., None, :, 2]
    return p[..., :2] / p[..., 2:3]


def _draw_poly(img: np.ndarray, polys: list[np.ndarray], color: tuple[int, ...]) -> None:
    """fillPoly with 1/16 px precision and anti-aliased edges; ``polys`` in canvas px."""
    pts = [np.rint(p * 16.0).astype(np.int32) for p in polys]
    cv2.fillPoly(img, pts, color, lineType=cv2.LINE_AA, shift=4)


def _smooth_noise(rng: np.random.Generator, shape: tuple[int, int], sigma_px: float) -> np.ndarray:
    """Zero-mean, unit-std low-pass noise (float32)."""
    n = cv2.GaussianBlur(rng.standard_normal(shape).astype(np.float32), (0, 0), max(sigma_px, 0.5))
    return n / max(float(n.std()), 1e-6)


class Scene:
    """One clip's precomputed world: simulation, camera poses, textures, lens map, and the truth of
    every frame (``truth``: column name → array over frames, as in ``truth.csv``).

    ``textures=False`` builds the geometry and the truth only (fast; :meth:`render_frame` then fails).
    """

    def __init__(self, config: SynthConfig, textures: bool = True):
        c = self.config = config
        self.W, self.H = c.width, c.height
        self.L = c.bridge.span_mm
        ss = np.random.SeedSequence(c.seed)
        rng_motion, rng_bg, rng_deck, rng_noise, rng_look = (np.random.default_rng(s) for s in ss.spawn(5))
        self.pts, self.times_s = frame_times(c)
        self.crossing: Crossing = simulate_crossing(
            c.bridge, c.vehicle, max(float(self.times_s[-1]), 1e-3), seed=c.seed
        )
        self._setup_camera()
        self.motion = _Motion(c.motion, c.duration_s, rng_motion)
        self._setup_poses()
        self._setup_lens(with_maps=textures)
        self.deck_depth_mm = c.deck_depth_px * self.mm_per_px()
        self.marker_y_mm = 0.5 * self.deck_depth_mm  # the markers sit mid-depth on the deck face
        self._setup_truth()
        if textures:
            self._setup_background(rng_bg)
            self._setup_deck(rng_deck)
            self._setup_noise(rng_noise)
        palette = [(40, 50, 190), (170, 90, 30), (30, 150, 220), (60, 140, 60), (150, 60, 140)]
        self.body_bgr = palette[int(rng_look.integers(len(palette)))]

    # --- geometry -------------------------------------------------------------------------------------
    def _setup_camera(self) -> None:
        c = self.config
        self.R0 = _rot(math.radians(c.pitch_deg), math.radians(c.yaw_deg), math.radians(c.roll_deg))
        target = np.array([0.5 * self.L, 150.0, 0.0])
        self.C0 = target - c.distance_mm * self.R0[2]  # optical axis = third row of R (world frame)
        frame_pts = np.array(
            [[x, y, 0.0] for x in (-FRAME_MARGIN_MM, self.L + FRAME_MARGIN_MM) for y in (-350.0, 800.0)]
        )
        for _ in range(8):  # shift the camera in its own x-y plane until the framed box is centred
            cam = (frame_pts - self.C0) @ self.R0.T
            n = cam[:, :2] / cam[:, 2:3]
            mid = 0.5 * (n.min(axis=0) + n.max(axis=0))
            self.C0 = self.C0 + (mid[0] * self.R0[0] + mid[1] * self.R0[1]) * c.distance_mm
        cam = (frame_pts - self.C0) @ self.R0.T
        n = cam[:, :2] / cam[:, 2:3]
        self.f = min(0.46 * self.W / np.abs(n[:, 0]).max(), 0.46 * self.H / np.abs(n[:, 1]).max())
        self.K = np.array([[self.f, 0.0, 0.5 * (self.W - 1)], [0.0, self.f, 0.5 * (self.H - 1)], [0, 0, 1.0]])

    def _setup_poses(self) -> None:
        mot = self.motion(self.times_s)
        self.R = np.stack([cv2.Rodrigues(m[:3])[0] @ self.R0 for m in mot])
        Cs = self.C0[None] + mot[:, 3:]
        if self.config.motion.dolly_mm:
            ramp = 0.5 - 0.5 * np.cos(np.pi * np.clip(self.times_s / self.config.duration_s, 0.0, 1.0))
            Cs = Cs + (ramp * self.config.motion.dolly_mm)[:, None] * self.R0[2][None]
        self.t = -np.einsum("kij,kj->ki", self.R, Cs)
        self.H_plane = np.einsum(
            "ij,kjl->kil", self.K, np.concatenate([self.R[:, :, :2], self.t[:, :, None]], axis=2)
        )
        self.H_far = np.einsum(
            "ij,kjl->kil",
            self.K,
            np.concatenate([self.R[:, :, :2], (FAR_PLANE_MM * self.R[:, :, 2] + self.t)[:, :, None]], axis=2),
        )
        t0 = -self.R0 @ self.C0
        self.H_far_base = self.K @ np.c_[self.R0[:, :2], FAR_PLANE_MM * self.R0[:, 2] + t0]

    def _setup_lens(self, with_maps: bool) -> None:
        self.dist = np.asarray(self.config.distortion, dtype=np.float64)
        self.has_lens = bool(np.any(self.dist != 0))
        self.offset = np.zeros(2)
        self.canvas_wh = (self.W, self.H)
        self.maps: tuple[np.ndarray, np.ndarray] | None = None
        if not self.has_lens or not with_maps:
            return
        u, v = np.meshgrid(np.arange(self.W, dtype=np.float64), np.arange(self.H, dtype=np.float64))
        crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-10)
        ideal = cv2.undistortPoints(
            np.stack([u, v], -1).reshape(-1, 1, 2), self.K, self.dist, None, None, self.K, crit
        ).reshape(self.H, self.W, 2)
        lo = np.floor(ideal.reshape(-1, 2).min(axis=0)) - 2
        hi = np.ceil(ideal.reshape(-1, 2).max(axis=0)) + 2
        self.offset = -np.minimum(lo, 0.0)
        size = np.maximum(hi, [self.W - 1, self.H - 1]) + self.offset + 1
        self.canvas_wh = (int(size[0]), int(size[1]))
        shifted = (ideal + self.offset).astype(np.float32)
        self.maps = cv2.convertMaps(shifted[..., 0], shifted[..., 1], cv2.CV_16SC2)

    def distort_px(self, ideal_px: np.ndarray) -> np.ndarray:
        """Ideal pinhole pixels (..., 2) → pixels of the delivered (distorted) image."""
        if not self.has_lens:
            return np.asarray(ideal_px, dtype=np.float64)
        p = np.asarray(ideal_px, dtype=np.float64)
        flat = p.reshape(-1, 2)
        rays = (np.c_[flat, np.ones(len(flat))] @ np.linalg.inv(self.K).T).reshape(-1, 1, 3)
        out, _ = cv2.projectPoints(rays, np.zeros(3), np.zeros(3), self.K, self.dist)
        return out.reshape(p.shape)

    def camera_spec(self) -> dict[str, Any] | None:
        """The true lens as the job spec's ``camera`` object, or None without distortion."""
        if not self.has_lens:
            return None
        return {
            "model": "pinhole",
            "fx": float(self.K[0, 0]),
            "fy": float(self.K[1, 1]),
            "cx": float(self.K[0, 2]),
            "cy": float(self.K[1, 2]),
            "skew": 0.0,
            "dist": [float(d) for d in self.dist],
        }

    def mm_per_px(self) -> float:
        """World mm per image px on the deck at midspan in the base view."""
        H = self.K @ np.c_[self.R0[:, :2], -self.R0 @ self.C0]
        p = _apply_h(H, np.array([[0.5 * self.L - 50, 0.0], [0.5 * self.L + 50, 0.0]]))
        return 100.0 / float(np.linalg.norm(p[1] - p[0]))

    # --- truth ----------------------------------------------------------------------------------------
    def _setup_truth(self) -> None:
        t, L = self.times_s, self.L
        cr = self.crossing
        self.marker_x = np.arange(1, 8) * L / 8.0
        self.ref_world = reference_world_mm(L)
        w = cr.deflection_mm(self.marker_x, t)  # (T, 7)
        bridge_world = np.stack([np.broadcast_to(self.marker_x, w.shape), self.marker_y_mm + w], axis=-1)
        ref_world = np.broadcast_to(self.ref_world, (len(t), 4, 2))
        self.point_world = np.concatenate([bridge_world, ref_world], axis=1)  # (T, 11, 2)
        ideal = _apply_h(self.H_plane, self.point_world)
        self.point_px = self.distort_px(ideal)
        self.marker_radius_mm = 0.5 * self.config.marker_diameter_px * self.mm_per_px()
        # local image scale (px per mm) at each point, from the homography's Jacobian
        e = 0.5
        ex, ey = np.array([e, 0.0]), np.array([0.0, e])
        dxp = _apply_h(self.H_plane, self.point_world + ex) - _apply_h(self.H_plane, self.point_world - ex)
        dyp = _apply_h(self.H_plane, self.point_world + ey) - _apply_h(self.H_plane, self.point_world - ey)
        self.point_scale = np.sqrt(np.abs(dxp[..., 0] * dyp[..., 1] - dxp[..., 1] * dyp[..., 0])) / (2 * e)

        self.axle_x = cr.axle_positions_mm(t)  # (T, J), rear first
        self.axle_wc = cr.contact_deflection_mm(t)
        self.axle_z = cr.axle_bounce_mm(t)
        self.veh_x = cr.vehicle_x_mm(t)
        wheel_idx = [0, self.axle_x.shape[1] - 1]
        self.wheel_centre = np.stack(
            [self.axle_x[:, wheel_idx], self.axle_wc[:, wheel_idx] - WHEEL_RADIUS_MM], -1
        )
        ang = np.linspace(0, 2 * np.pi, 72, endpoint=False)
        circle = WHEEL_RADIUS_MM * np.c_[np.cos(ang), np.sin(ang)]
        outline = self.wheel_centre[:, :, None, :] + circle[None, None]  # (T, 2, 72, 2)
        img = self.distort_px(_apply_h(self.H_plane[:, None], outline))
        lo, hi = img.min(axis=2), img.max(axis=2)
        self.wheel_box = np.concatenate([lo, hi - lo], axis=-1)  # (T, 2, 4): x, y, w, h

        truth: dict[str, np.ndarray] = {"t_s": t}
        for i, pid in enumerate(BRIDGE_IDS):
            truth[f"{pid}_dx_mm"] = self.point_world[:, i, 0] - self.point_world[0, i, 0]
            truth[f"{pid}_dy_mm"] = self.point_world[:, i, 1] - self.point_world[0, i, 1]
        for i, pid in enumerate(BRIDGE_IDS + REFERENCE_IDS):
            truth[f"{pid}_x_px"] = self.point_px[:, i, 0]
            truth[f"{pid}_y_px"] = self.point_px[:, i, 1]
        truth["x_mm"] = self.veh_x
        truth["speed_mm_s"] = cr.vehicle_speed_mm_s(t)
        for j, wid in enumerate(WHEEL_IDS):
            truth[f"{wid}_x_mm"] = self.wheel_centre[:, j, 0]
            truth[f"{wid}_y_mm"] = self.wheel_centre[:, j, 1]
        for j, wid in enumerate(WHEEL_IDS):
            for k, name in enumerate(("x", "y", "w", "h")):
                truth[f"{wid}_box_{name}_px"] = self.wheel_box[:, j, k]
        self.truth = truth

    # --- textures -------------------------------------------------------------------------------------
    def _setup_background(self, rng: np.random.Generator) -> None:
        """The far plane's texture, drawn in base-view pixels with a margin: sky, a skyline of buildings
        with windows, trees, ground and water (rich in corners); scaled with the frame size."""
        W, H = self.W, self.H
        s = W / 1920.0
        m = math.ceil(0.15 * W)
        self.bg_margin = m
        Wt, Ht = W + 2 * m, H + 2 * m
        y = np.linspace(0.0, 1.0, Ht, dtype=np.float32)[:, None, None]
        sky = np.array([228, 196, 150], np.float32) * (1 - y) + np.array([238, 228, 214], np.float32) * y
        tex = np.empty((Ht, Wt, 3), np.uint8)
        tex[:] = sky.astype(np.uint8)
        horizon = int(m + 0.40 * H)
        for _ in range(int(14 * Wt / W)):  # clouds
            cx, cy = rng.uniform(0, Wt), rng.uniform(0, horizon * 0.6)
            ax = (int(rng.uniform(60, 160) * s), int(rng.uniform(15, 40) * s))
            cv2.ellipse(tex, (int(cx), int(cy)), ax, 0, 0, 360, (245, 243, 240), -1, cv2.LINE_AA)
        x = 0.0
        while x < Wt:  # buildings
            bw, bh = rng.uniform(50, 170) * s, rng.uniform(90, 300) * s
            top = horizon - bh
            col = tuple(int(v) for v in rng.uniform([90, 100, 110], [190, 200, 215]))
            cv2.rectangle(tex, (int(x), int(top)), (int(x + bw), horizon + 5), col, -1)
            ww, wh, gap = rng.uniform(5, 10) * s, rng.uniform(7, 13) * s, rng.uniform(5, 10) * s
            nx, ny = int((bw - gap) // (ww + gap)), int((bh - gap) // (wh + gap))
            for i in range(max(nx, 0)):
                for j in range(max(ny, 0)):
                    lit = rng.random() < 0.3
                    wc = (150, 205, 230) if lit else tuple(int(0.45 * v) for v in col)
                    x0, y0 = x + gap + i * (ww + gap), top + gap + j * (wh + gap)
                    cv2.rectangle(tex, (int(x0), int(y0)), (int(x0 + ww), int(y0 + wh)), wc, -1)
            x += bw + rng.uniform(0, 25) * s
        tex[horizon:] = (88, 128, 104)  # ground
        water_top = int(m + 0.78 * H)
        tex[water_top:] = (135, 112, 84)
        for _ in range(int(160 * Wt / W)):  # trees along the horizon
            cx, cy = rng.uniform(0, Wt), horizon - rng.uniform(-20, 60) * s
            r = rng.uniform(14, 38) * s
            cv2.rectangle(
                tex, (int(cx - 2 * s), int(cy)), (int(cx + 2 * s), int(cy + r * 1.6)), (40, 60, 80), -1
            )
            for _ in range(5):
                g = tuple(int(v) for v in rng.uniform([30, 90, 30], [80, 160, 90]))
                cv2.circle(
                    tex,
                    (int(cx + rng.normal(0, r * 0.4)), int(cy + rng.normal(0, r * 0.3))),
                    int(r * rng.uniform(0.5, 0.9)),
                    g,
                    -1,
                    cv2.LINE_AA,
                )
        n_ground = int(2500 * Wt * (Ht - horizon) / (W * H))
        gx, gy = rng.uniform(0, Wt, n_ground), rng.uniform(horizon, water_top, n_ground)
        gc = rng.uniform([40, 70, 50], [140, 180, 150], (n_ground, 3)).astype(int)
        gr = rng.uniform(2, 6, n_ground) * s
        for xx, yy, cc, rr in zip(gx, gy, gc, gr, strict=True):  # stones, tufts
            cv2.rectangle(
                tex, (int(xx), int(yy)), (int(xx + rr), int(yy + 0.7 * rr)), tuple(int(v) for v in cc), -1
            )
        n_water = int(900 * Wt / W)
        wx, wy = rng.uniform(0, Wt, n_water), rng.uniform(water_top, Ht, n_water)
        wl = rng.uniform(10, 40, n_water) * s
        for xx, yy, ll in zip(wx, wy, wl, strict=True):  # ripples
            cv2.line(tex, (int(xx), int(yy)), (int(xx + ll), int(yy)), (175, 158, 135), max(1, int(2 * s)))
        mod = _smooth_noise(rng, (Ht, Wt), 25 * s)[..., None] * 10.0
        tex = cv2.GaussianBlur(np.clip(tex + mod, 0, 255).astype(np.uint8), (0, 0), 0.6 * max(s, 0.5))
        self.bg_tex = tex
        self.H_bg_inv = np.linalg.inv(self.H_far_base) @ np.array([[1, 0, -m], [0, 1, -m], [0, 0, 1.0]])

    def _setup_deck(self, rng: np.random.Generator) -> None:
        """The deck face's texture in world mm (faint), sampled at 1.5× the image scale."""
        self.deck_ppm = 1.5 / self.mm_per_px()  # texture px per mm
        self.deck_pad_mm = 30.0
        h = math.ceil((self.deck_depth_mm + 2 * self.deck_pad_mm) * self.deck_ppm) + 1
        w = math.ceil((self.L + 2 * self.deck_pad_mm) * self.deck_ppm) + 1
        base = np.empty((h, w, 3), np.float32)
        base[:] = _DECK_BGR
        base += _smooth_noise(rng, (h, w), 6.0 * self.deck_ppm)[..., None] * 2.5
        base += _smooth_noise(rng, (h, w), 1.0)[..., None] * 1.2
        yy = (np.arange(h) / self.deck_ppm - self.deck_pad_mm)[:, None]
        band = 0.15 * self.deck_depth_mm
        base[((yy >= 0) & (yy < band)).ravel()] -= 60.0  # the road's edge
        base[((yy > self.deck_depth_mm - band) & (yy <= self.deck_depth_mm)).ravel()] -= 30.0  # shadow
        self.deck_tex = np.clip(base, 0, 255).astype(np.uint8)
        self.deck_xg = np.linspace(0.0, self.L, 257)
        self.deck_w = self.crossing.deflection_mm(self.deck_xg, self.times_s).astype(np.float32)  # (T, 257)

    def _setup_noise(self, rng: np.random.Generator) -> None:
        self.noise: tuple[np.ndarray, np.ndarray] | None = None
        if self.config.noise_sigma > 0:
            shape = (self.H + _NOISE_PAD, self.W + _NOISE_PAD, 3)
            n = np.rint(rng.standard_normal(shape, dtype=np.float32) * self.config.noise_sigma)
            self.noise = (np.clip(n, 0, 255).astype(np.uint8), np.clip(-n, 0, 255).astype(np.uint8))
            self.noise_offsets = rng.integers(0, _NOISE_PAD, size=(len(self.times_s), 2))

    # --- rendering ------------------------------------------------------------------------------------
    def _canvas_h(self, k: int) -> np.ndarray:
        """Bridge plane (world mm) → canvas px in frame k."""
        return np.array([[1, 0, self.offset[0]], [0, 1, self.offset[1]], [0, 0, 1.0]]) @ self.H_plane[k]

    def render_frame(self, k: int) -> np.ndarray:
        """Frame k, BGR uint8 (height, width, 3)."""
        T_off = np.array([[1, 0, self.offset[0]], [0, 1, self.offset[1]], [0, 0, 1.0]])
        H_bg = T_off @ self.H_far[k] @ self.H_bg_inv
        canvas = cv2.warpPerspective(
            self.bg_tex, H_bg, self.canvas_wh, flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE
        )
        Hc = self._canvas_h(k)
        self._draw_abutments(canvas, Hc)
        self._draw_deck(canvas, Hc, k)
        self._draw_vehicle(canvas, Hc, k)
        if self.maps is not None:
            frame = cv2.remap(canvas, self.maps[0], self.maps[1], cv2.INTER_LINEAR)
        else:
            frame = canvas
        self._draw_markers(frame, k)
        if self.noise is not None:
            dy, dx = self.noise_offsets[k]
            cv2.add(frame, self.noise[0][dy : dy + self.H, dx : dx + self.W], dst=frame)
            cv2.subtract(frame, self.noise[1][dy : dy + self.H, dx : dx + self.W], dst=frame)
        return frame

    def _draw_abutments(self, img: np.ndarray, Hc: np.ndarray) -> None:
        L, a = self.L, ABUTMENT_WALL_MM
        deep = 4000.0
        left = np.array(
            [
                [-1500.0, 0],
                [0, 0],
                [0, deep],
                [-a, deep],
                [-a, self.deck_depth_mm],
                [-1500, self.deck_depth_mm],
            ]
        )
        right = left * [-1, 1] + [L, 0]
        polys = [_apply_h(Hc, p) for p in (left, right)]
        _draw_poly(img, polys, _CONCRETE_BGR)
        road = [
            np.array([[-1500.0, 0], [0, 0], [0, 10], [-1500, 10]]),
            np.array([[L, 0], [L + 1500, 0], [L + 1500, 10], [L, 10]]),
        ]
        _draw_poly(img, [_apply_h(Hc, p) for p in road], (110, 112, 118))
        seat = [np.array([[-a, 700.0], [0, 700], [0, 740], [-a, 740]])]  # a construction joint
        seat.append(seat[0] * [-1, 1] + [L, 0])
        _draw_poly(img, [_apply_h(Hc, p) for p in seat], (140, 144, 148))

    def _draw_deck(self, img: np.ndarray, Hc: np.ndarray, k: int) -> None:
        """The deck band, deflected: each canvas pixel samples the texture at (X, Y − w(X))."""
        L = self.L
        wmax = float(np.abs(self.deck_w[k]).max()) + 2.0
        corners = np.array(
            [[0, -wmax], [L, -wmax], [L, self.deck_depth_mm + wmax], [0, self.deck_depth_mm + wmax]]
        )
        c = _apply_h(Hc, corners)
        x0, y0 = np.floor(c.min(axis=0)).astype(int) - 1
        x1, y1 = np.ceil(c.max(axis=0)).astype(int) + 2
        cw, ch = self.canvas_wh
        x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, cw), min(y1, ch)
        if x1 <= x0 or y1 <= y0:
            return
        Hi = np.linalg.inv(Hc).astype(np.float32)
        u = np.arange(x0, x1, dtype=np.float32)[None, :]
        v = np.arange(y0, y1, dtype=np.float32)[:, None]
        den = Hi[2, 0] * u + Hi[2, 1] * v + Hi[2, 2]
        X = (Hi[0, 0] * u + Hi[0, 1] * v + Hi[0, 2]) / den
        Y = (Hi[1, 0] * u + Hi[1, 1] * v + Hi[1, 2]) / den
        Yd = Y - np.interp(X, self.deck_xg, self.deck_w[k]).astype(np.float32)
        ppm = 1.0 / self.mm_per_px()
        alpha = np.clip(np.minimum(Yd, self.deck_depth_mm - Yd) * ppm + 0.5, 0, 1)
        alpha *= np.clip(np.minimum(X, L - X) * ppm + 0.5, 0, 1)
        if not alpha.any():
            return
        mx = (X + self.deck_pad_mm) * self.deck_ppm
        my = (Yd + self.deck_pad_mm) * self.deck_ppm
        sample = cv2.remap(self.deck_tex, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        roi = img[y0:y1, x0:x1]
        a = alpha[..., None]
        roi[:] = (roi + a * (sample.astype(np.float32) - roi) + 0.5).astype(np.uint8)

    def _draw_vehicle(self, img: np.ndarray, Hc: np.ndarray, k: int) -> None:
        """Body (following the axles' bounce) and two rolling wheels, as projected world outlines."""
        xs, zs = self.axle_x[k], self.axle_z[k]
        xr, xf, zr, zf = xs[0], xs[-1], zs[0], zs[-1]
        span = max(xf - xr, 1e-6)

        def bounce(x: np.ndarray) -> np.ndarray:
            return zr + (zf - zr) * (x - xr) / span if xs.size > 1 else np.full_like(x, zr)

        xv = self.veh_x[k]
        body = np.array(
            [[xv - 330, -40.0], [xv + 330, -40], [xv + 330, -205], [xv + 250, -215], [xv - 330, -215]]
        )
        cab = np.array([[xv - 210, -215.0], [xv + 140, -215], [xv + 90, -305], [xv - 190, -305]])
        win = np.array([[xv - 180, -225.0], [xv + 115, -225], [xv + 78, -292], [xv - 165, -292]])
        stripe = np.array([[xv - 330, -120.0], [xv + 330, -120], [xv + 330, -135], [xv - 330, -135]])
        parts = []
        for p in (body, cab, win, stripe):
            q = p.copy()
            q[:, 1] += bounce(q[:, 0])
            parts.append(_apply_h(Hc, q))
        _draw_poly(img, parts[:2], self.body_bgr)
        _draw_poly(img, [parts[2]], (90, 70, 50))
        _draw_poly(img, [parts[3]], (235, 235, 235))
        ang = np.linspace(0, 2 * np.pi, 48, endpoint=False)
        unit = np.c_[np.cos(ang), np.sin(ang)]
        tyres, rims, hubs, spokes = [], [], [], []
        for j in range(2):
            cx, cy = self.wheel_centre[k, j]
            roll = cx / WHEEL_RADIUS_MM  # rolling without slip along +X (Y down: clockwise on screen)
            ctr = np.array([cx, cy])
            tyres.append(_apply_h(Hc, ctr + WHEEL_RADIUS_MM * unit))
            rims.append(_apply_h(Hc, ctr + 44.0 * unit))
            hubs.append(_apply_h(Hc, ctr + 11.0 * unit))
            for s in range(5):
                th = roll + 2 * np.pi * s / 5
                d, n = np.array([np.cos(th), np.sin(th)]), np.array([-np.sin(th), np.cos(th)])
                quad = np.array(
                    [ctr + 8 * d + 4 * n, ctr + 43 * d + 5 * n, ctr + 43 * d - 5 * n, ctr + 8 * d - 4 * n]
                )
                spokes.append(_apply_h(Hc, quad))
        _draw_poly(img, tyres, (28, 28, 30))
        _draw_poly(img, rims, (175, 178, 180))
        _draw_poly(img, spokes, (70, 72, 76))
        _draw_poly(img, hubs, (215, 215, 215))

    def _draw_markers(self, img: np.ndarray, k: int) -> None:
        """Dark round dots with sub-pixel centres (a disk with a Gaussian edge), blended in place."""
        centres = self.point_px[k]
        radii = self.marker_radius_mm * self.point_scale[k]
        h = math.ceil(radii.max() + 3 * _DOT_EDGE_PX) + 1
        base = np.rint(centres).astype(int) - h
        g = np.arange(2 * h + 1)
        dx = base[:, 0, None, None] + g[None, None, :] - centres[:, 0, None, None]
        dy = base[:, 1, None, None] + g[None, :, None] - centres[:, 1, None, None]
        d = np.hypot(dx, dy)
        alpha = 0.5 * erfc((d - radii[:, None, None]) / (math.sqrt(2) * _DOT_EDGE_PX))
        for (bx, by), a in zip(base, alpha, strict=True):
            x0, y0, x1, y1 = max(bx, 0), max(by, 0), min(bx + 2 * h + 1, self.W), min(by + 2 * h + 1, self.H)
            if x1 <= x0 or y1 <= y0:
                continue
            aa = a[y0 - by : y1 - by, x0 - bx : x1 - bx, None]
            roi = img[y0:y1, x0:x1]
            roi[:] = np.clip(roi * (1 - aa) + _DOT_BGR * aa + 0.5, 0, 255).astype(np.uint8)

    # --- the job spec ---------------------------------------------------------------------------------
    def spec(self) -> dict[str, Any]:
        """The job spec (CONTRACT §2) for this clip, with the points as a user would pick them in frame 0."""
        px = self.point_px[0]
        bridge = [
            {
                "id": pid,
                "pixel": [round(float(px[i, 0]), 1), round(float(px[i, 1]), 1)],
                "label": f"{i + 1}/8 L",
            }
            for i, pid in enumerate(BRIDGE_IDS)
        ]
        refs = [
            {
                "id": pid,
                "pixel": [round(float(px[7 + i, 0]), 1), round(float(px[7 + i, 1]), 1)],
                "world_mm": [float(self.ref_world[i, 0]), float(self.ref_world[i, 1])],
            }
            for i, pid in enumerate(REFERENCE_IDS)
        ]
        b, v = self.config.bridge, self.config.vehicle
        return {
            "version": 1,
            "frame": 0,
            "bridge_points": bridge,
            "reference_points": refs,
            "camera": self.camera_spec(),
            "tracking": {"method": "pfp"},
            "vehicle": {"mode": "off"},
            "tfa": None,
            "vbi_model": {
                "span_mm": float(b.span_mm),
                "span_start_mm": 0.0,
                "bridge_freqs_hz": [float(f) for f in b.modal_freqs_hz()],
                "vehicle_freq_hz": float(v.freq_hz),
                "mass_ratio": float(v.mass_kg / b.mass_kg),
                "speed_mm_s": float(v.speed_mm_s),
                "entry_s": float(v.entry_s),
            },
        }


class SynthOutput(NamedTuple):
    """Paths of the files :func:`render` wrote."""

    clip: Path
    spec: Path
    truth: Path


def render(
    config: SynthConfig, out_dir: str | Path, on_progress: Callable[[float], None] | None = None
) -> SynthOutput:
    """Render the clip of ``config`` into ``out_dir``: ``clip.mp4``, ``spec.json``, ``truth.csv``.

    Frames are rendered and encoded one at a time (never the whole clip in memory; a worker thread
    renders up to two frames ahead of the encoder, as cv2 and numpy release the GIL); ``on_progress``
    receives the fraction done (0..1) after each frame.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    scene = Scene(config)
    paths = SynthOutput(out / "clip.mp4", out / "spec.json", out / "truth.csv")
    paths.spec.write_text(json.dumps(scene.spec(), indent=2) + "\n")
    names = list(scene.truth)
    columns = np.stack([scene.truth[n] for n in names], axis=1)
    n = len(scene.times_s)
    container = av.open(str(paths.clip), mode="w")
    try:
        stream = container.add_stream("libx264", rate=Fraction(config.fps).limit_denominator(1001))
        stream.width, stream.height, stream.pix_fmt = config.width, config.height, "yuv420p"
        stream.time_base = TIME_BASE
        stream.codec_context.time_base = TIME_BASE
        stream.options = {"crf": str(config.crf), "preset": config.preset}
        if config.x264_params:
            stream.options = {**stream.options, "x264-params": config.x264_params}

        def yuv_frame(k: int) -> np.ndarray:
            return cv2.cvtColor(scene.render_frame(k), cv2.COLOR_BGR2YUV_I420)

        with paths.truth.open("w", newline="") as fh, ThreadPoolExecutor(max_workers=1) as pool:
            writer = csv.writer(fh)
            writer.writerow(names)
            ahead = deque(pool.submit(yuv_frame, k) for k in range(min(2, n)))
            for k in range(n):
                yuv = ahead.popleft().result()
                if k + 2 < n:
                    ahead.append(pool.submit(yuv_frame, k + 2))
                frame = av.VideoFrame.from_ndarray(yuv, format="yuv420p")
                frame.pts = int(scene.pts[k])
                frame.time_base = TIME_BASE
                for packet in stream.encode(frame):
                    container.mux(packet)
                writer.writerow([repr(float(x)) for x in columns[k]])
                if on_progress is not None:
                    on_progress((k + 1) / n)
            for packet in stream.encode():
                container.mux(packet)
    finally:
        container.close()
    return paths


def load_truth(path: str | Path) -> dict[str, np.ndarray]:
    """Read ``truth.csv``: column name → float array over frames."""
    with Path(path).open(newline="") as fh:
        header = next(csv.reader(fh))
        data = np.loadtxt(fh, delimiter=",", ndmin=2)
    return {name: data[:, i] for i, name in enumerate(header)}


def frame_motion_px(truth: dict[str, np.ndarray]) -> np.ndarray:
    """Frame-to-frame image motion of the scene (px): the mean displacement of the reference points
    between consecutive frames; shape (frames − 1,)."""
    xy = np.stack([np.stack([truth[f"{r}_x_px"], truth[f"{r}_y_px"]], -1) for r in REFERENCE_IDS], 1)
    return np.linalg.norm(np.diff(xy, axis=0), axis=-1).mean(axis=1)
