"""Vehicle–bridge interaction: moving sprung masses on a simply supported beam (modal superposition).

Units: mm, s, kg, Hz (forces in kg·mm/s²). Deflection ``w(x, t) = Σ q_n(t)·sin(nπx/L)`` is **downward
positive**, like the world Y axis of the job spec. Each axle is a sprung mass ``m`` on a spring ``k`` and a
dashpot ``c`` (massless wheel always in contact); its bounce ``z`` (downward positive) is measured from
its static equilibrium on a rigid road. The force of axle j on the beam (downward) is

    F_j = m·g + k·(z_j − w_c) + c·(ż_j − ẇ_c),    ẇ_c = ∂w/∂t + v·∂w/∂x   at x_j,

and zero off the span, where the road is rigid and flat (``w_c = 0``). Mode n (modal mass m_b/2):

    q̈_n + 2ζ_n ω_n q̇_n + ω_n² q_n = (2/m_b)·Σ_j F_j φ_n(x_j) + a_n(t),

with ``a_n`` an optional band-limited random ambient forcing (per unit modal mass) that keeps the modes
visible before and after the crossing. The ODE is integrated with ``solve_ivp`` in pieces between the
instants an axle enters or leaves the span, with dense output, so any quantity can be read at any time.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy.integrate import OdeSolution, solve_ivp

from .errors import InputError

MAX_STEP_PER_PERIOD = 8.0
G_MM_S2 = 9810.0
"""Gravity, mm/s²."""


@dataclass(frozen=True)
class BridgeParams:
    """A simply supported beam.

    Parameters
    ----------
    span_mm : span L, mm.
    mass_kg : total mass of the span m_b, kg (modal mass m_b/2).
    freqs_hz : the first modal frequencies, Hz; modes beyond them (up to ``n_modes``) get n²·f_1.
    n_modes : number of modes (≥ 1; the default ``None`` means ``max(3, len(freqs_hz))``).
    damping : modal damping ratio ζ, one for all modes or one per mode.
    ambient_rms_mm : RMS of the stationary ambient response of the bridge alone, mm (0 turns ambient off):
        one value (mode 1's; the other modes get the same flat force spectrum in ``ambient_band_hz``) or
        one per mode.
    ambient_band_hz : band of the ambient forcing, Hz.
    """

    span_mm: float = 3000.0
    mass_kg: float = 23.0 / 0.27
    freqs_hz: tuple[float, ...] = (4.7, 19.1)
    n_modes: int | None = None
    damping: float | tuple[float, ...] = 0.01
    ambient_rms_mm: float | tuple[float, ...] = 0.25
    ambient_band_hz: tuple[float, float] = (1.0, 60.0)

    def __post_init__(self) -> None:
        if not self.span_mm > 0:
            raise InputError(f"bridge.span_mm must be positive, got {self.span_mm}")
        if not self.mass_kg > 0:
            raise InputError(f"bridge.mass_kg must be positive, got {self.mass_kg}")
        if len(self.freqs_hz) == 0 or any(not f > 0 for f in self.freqs_hz):
            raise InputError(f"bridge.freqs_hz must be positive frequencies, got {self.freqs_hz}")
        if self.n_modes is not None and self.n_modes < len(self.freqs_hz):
            raise InputError(f"bridge.n_modes ({self.n_modes}) is fewer than freqs_hz ({len(self.freqs_hz)})")
        zeta = np.atleast_1d(np.asarray(self.damping, dtype=float))
        if zeta.size not in (1, self.modes) or np.any(zeta < 0) or np.any(zeta >= 1):
            raise InputError(f"bridge.damping must be in [0, 1), one or one per mode, got {self.damping}")
        amb = np.atleast_1d(np.asarray(self.ambient_rms_mm, dtype=float))
        if amb.size not in (1, self.modes) or np.any(amb < 0):
            raise InputError(f"bridge.ambient_rms_mm must be ≥ 0, one value or one per mode, got {amb}")
        lo, hi = self.ambient_band_hz
        if not 0 <= lo < hi:
            raise InputError(f"bridge.ambient_band_hz must be (lo, hi), 0 ≤ lo < hi, got {(lo, hi)}")

    @property
    def modes(self) -> int:
        """Number of modes."""
        return self.n_modes if self.n_modes is not None else max(3, len(self.freqs_hz))

    def modal_freqs_hz(self) -> np.ndarray:
        """f_n, Hz, shape (modes,): ``freqs_hz`` then n²·f_1."""
        n = np.arange(1, self.modes + 1)
        f = n**2 * float(self.freqs_hz[0])
        f[: len(self.freqs_hz)] = self.freqs_hz
        return f

    def damping_ratios(self) -> np.ndarray:
        """ζ_n, shape (modes,)."""
        return np.broadcast_to(np.atleast_1d(np.asarray(self.damping, dtype=float)), (self.modes,)).copy()

    def mode_shapes(self, x_mm: np.ndarray) -> np.ndarray:
        """φ_n(x) = sin(nπx/L), zero off the span; shape (len(x), modes)."""
        x = np.atleast_1d(np.asarray(x_mm, dtype=float))
        n = np.arange(1, self.modes + 1)
        phi = np.sin(np.pi * np.outer(x, n) / self.span_mm)
        phi[(x < 0) | (x > self.span_mm)] = 0.0
        return phi


@dataclass(frozen=True)
class VehicleParams:
    """A vehicle of identical axles, each a sprung mass, at constant speed.

    Parameters
    ----------
    mass_kg : total sprung mass, kg, shared equally by the axles.
    n_axles : number of axles, spread evenly over the wheelbase.
    wheelbase_mm : distance from the rear to the front axle, mm.
    freq_hz : natural frequency of each axle's mass on its suspension, Hz.
    damping : damping ratio of the suspension.
    speed_mm_s : constant speed along +X, mm/s (> 0).
    entry_s : time when the vehicle's midpoint (the midpoint of its axles) passes x = 0, s.
    """

    mass_kg: float = 23.0
    n_axles: int = 2
    wheelbase_mm: float = 400.0
    freq_hz: float = 3.0
    damping: float = 0.05
    speed_mm_s: float = 1000.0
    entry_s: float = 1.0

    def __post_init__(self) -> None:
        if not self.mass_kg > 0:
            raise InputError(f"vehicle.mass_kg must be positive, got {self.mass_kg}")
        if self.n_axles < 1:
            raise InputError(f"vehicle.n_axles must be ≥ 1, got {self.n_axles}")
        if self.wheelbase_mm < 0 or (self.n_axles > 1 and self.wheelbase_mm == 0):
            raise InputError(f"vehicle.wheelbase_mm must be positive, got {self.wheelbase_mm}")
        if not self.freq_hz > 0:
            raise InputError(f"vehicle.freq_hz must be positive, got {self.freq_hz}")
        if not 0 <= self.damping < 1:
            raise InputError(f"vehicle.damping must be in [0, 1), got {self.damping}")
        if not self.speed_mm_s > 0:
            raise InputError(f"vehicle.speed_mm_s must be positive, got {self.speed_mm_s}")

    @property
    def axle_mass_kg(self) -> float:
        """Sprung mass per axle, kg."""
        return self.mass_kg / self.n_axles

    def axle_offsets_mm(self) -> np.ndarray:
        """Axle positions relative to the vehicle's midpoint, mm, rear (most negative) first."""
        if self.n_axles == 1:
            return np.zeros(1)
        return np.linspace(-0.5 * self.wheelbase_mm, 0.5 * self.wheelbase_mm, self.n_axles)


def static_deflection_mm(
    bridge: BridgeParams,
    load_x_mm: Sequence[float] | np.ndarray,
    load_n: Sequence[float] | np.ndarray,
    x_mm: np.ndarray,
) -> np.ndarray:
    """Static deflection (mm, downward positive) of the modal model under point loads.

    ``Σ_n Σ_j P_j φ_n(a_j) φ_n(x) / (m_b/2 · ω_n²)``: the modal-series limit, which for f_n = n²·f_1 converges
    to the Euler–Bernoulli influence line (``EI = ω_1² (m_b/L) (L/π)⁴``) as the number of modes grows.

    Parameters
    ----------
    load_x_mm : load positions a_j, mm.  load_n : loads P_j, kg·mm/s² (downward positive).
    x_mm : where to evaluate, mm.  Returns shape (len(x_mm),).
    """
    w2 = (2 * np.pi * bridge.modal_freqs_hz()) ** 2
    q = (np.asarray(load_n, float) @ bridge.mode_shapes(load_x_mm)) / (0.5 * bridge.mass_kg * w2)
    return bridge.mode_shapes(x_mm) @ q


@dataclass
class Crossing:
    """The simulated response; read it at any times within ``[0, t_end_s]``.

    Time arguments are arrays of seconds; every method returns arrays with time along axis 0.
    """

    bridge: BridgeParams
    vehicle: VehicleParams
    t_end_s: float
    seed: int
    _sol: OdeSolution = field(repr=False)

    def _state(self, t_s: np.ndarray) -> np.ndarray:
        t = np.atleast_1d(np.asarray(t_s, dtype=float))
        if t.size and (t.min() < -1e-9 or t.max() > self.t_end_s + 1e-9):
            raise ValueError(f"times outside the simulated [0, {self.t_end_s}] s")
        return np.atleast_2d(self._sol(np.clip(t, 0.0, self.t_end_s))).reshape(-1, t.size).T

    def modal_displacement_mm(self, t_s: np.ndarray) -> np.ndarray:
        """q_n(t), mm, shape (len(t), modes)."""
        return self._state(t_s)[:, : self.bridge.modes]

    def modal_velocity_mm_s(self, t_s: np.ndarray) -> np.ndarray:
        """q̇_n(t), mm/s, shape (len(t), modes)."""
        n = self.bridge.modes
        return self._state(t_s)[:, n : 2 * n]

    def deflection_mm(self, x_mm: np.ndarray, t_s: np.ndarray) -> np.ndarray:
        """w(x, t), mm, downward positive, zero off the span; shape (len(t), len(x))."""
        return self.modal_displacement_mm(t_s) @ self.bridge.mode_shapes(x_mm).T

    def vehicle_x_mm(self, t_s: np.ndarray) -> np.ndarray:
        """Position of the vehicle's midpoint along X, mm, shape (len(t),)."""
        t = np.atleast_1d(np.asarray(t_s, dtype=float))
        return self.vehicle.speed_mm_s * (t - self.vehicle.entry_s)

    def vehicle_speed_mm_s(self, t_s: np.ndarray) -> np.ndarray:
        """Vehicle speed, mm/s, shape (len(t),)."""
        return np.full(np.atleast_1d(t_s).shape, float(self.vehicle.speed_mm_s))

    def axle_positions_mm(self, t_s: np.ndarray) -> np.ndarray:
        """Axle positions along X, mm, shape (len(t), n_axles), rear first."""
        return self.vehicle_x_mm(t_s)[:, None] + self.vehicle.axle_offsets_mm()[None, :]

    def axle_bounce_mm(self, t_s: np.ndarray) -> np.ndarray:
        """Vertical displacement z_j of each axle's sprung mass, mm, downward positive, from its static
        equilibrium on a rigid road; shape (len(t), n_axles)."""
        n = self.bridge.modes
        return self._state(t_s)[:, 2 * n : 2 * n + self.vehicle.n_axles]

    def contact_deflection_mm(self, t_s: np.ndarray) -> np.ndarray:
        """Road displacement under each axle (the deck's deflection there, 0 off the span), mm,
        shape (len(t), n_axles)."""
        q = self.modal_displacement_mm(t_s)
        x = self.axle_positions_mm(t_s)
        phi = self.bridge.mode_shapes(x.ravel()).reshape(*x.shape, -1)
        return np.einsum("tjn,tn->tj", phi, q)


class _Ambient:
    """Random-phase multisine a_n(t) per unit modal mass (mm/s²), one independent draw per mode, flat in
    the band, periodic over ≥ 2·t_end (so it does not repeat within the crossing), scaled so that the
    stationary response of mode 1 (or of each mode) has RMS ``ambient_rms_mm``. Evaluated by cubic
    Hermite interpolation of its exact samples and derivatives on a grid 16× finer than the band's top
    (C¹, and cheap in the ODE's right side)."""

    def __init__(self, bridge: BridgeParams, t_end_s: float, rng: np.random.Generator):
        lo, hi = bridge.ambient_band_hz
        f_n = bridge.modal_freqs_hz()
        zeta = bridge.damping_ratios()
        period = max(2.0 * t_end_s, 4.0)
        m = int(np.ceil(period * 16.0 * max(hi, 1.0)))
        self.dt = period / m
        f = np.fft.rfftfreq(m, self.dt)
        band = (f >= lo) & (f <= hi) & (f > 0)
        phase = rng.uniform(0.0, 2 * np.pi, size=(bridge.modes, f.size))
        spec = np.where(band, np.exp(1j * phase), 0.0)
        w, wn = 2 * np.pi * f, 2 * np.pi * f_n[:, None]
        q_spec = spec / (wn**2 - w**2 + 2j * zeta[:, None] * wn * w)  # periodic steady-state response
        rms = np.sqrt(2.0 * np.sum(np.abs(q_spec) ** 2, axis=1)) / m  # Parseval over the rfft bins
        target = np.atleast_1d(np.asarray(bridge.ambient_rms_mm, dtype=float))
        scale = (target / rms if target.size > 1 else np.full(bridge.modes, target[0] / rms[0]))[:, None]
        n_grid = int(np.ceil(t_end_s / self.dt)) + 3
        idx = np.arange(n_grid) % m
        self.a = np.fft.irfft(spec * scale, m, axis=1)[:, idx].T.copy()  # (grid, modes)
        self.da = np.fft.irfft(1j * w * spec * scale, m, axis=1)[:, idx].T.copy() * self.dt
        self.q0 = np.fft.irfft(q_spec * scale, m, axis=1)[:, 0]
        self.qd0 = np.fft.irfft(1j * w * q_spec * scale, m, axis=1)[:, 0]

    def __call__(self, t: float) -> np.ndarray:
        s = t / self.dt
        i = min(max(int(s), 0), len(self.a) - 2)
        u = s - i
        u2, u3 = u * u, u * u * u
        return (
            (2 * u3 - 3 * u2 + 1) * self.a[i]
            + (u3 - 2 * u2 + u) * self.da[i]
            + (-2 * u3 + 3 * u2) * self.a[i + 1]
            + (u3 - u2) * self.da[i + 1]
        )


def simulate_crossing(
    bridge: BridgeParams,
    vehicle: VehicleParams,
    t_end_s: float,
    seed: int = 0,
    initial_modal_velocity_mm_s: Sequence[float] | None = None,
    rtol: float = 1e-8,
) -> Crossing:
    """Integrate the vehicle–bridge system from t = 0 to ``t_end_s`` (s).

    At t = 0 every axle is in static equilibrium (on the beam's static deflection if already on the
    span), plus the stationary ambient state (deterministic for ``seed``) and, if given, an initial modal
    velocity q̇_n(0) (mm/s, one value per mode, for free-vibration studies).
    """
    if not t_end_s > 0:
        raise InputError(f"t_end_s must be positive, got {t_end_s}")
    N, J, L = bridge.modes, vehicle.n_axles, bridge.span_mm
    n = np.arange(1, N + 1)
    wn = 2 * np.pi * bridge.modal_freqs_hz()
    zeta = bridge.damping_ratios()
    M = 0.5 * bridge.mass_kg
    m = vehicle.axle_mass_kg
    wv = 2 * np.pi * vehicle.freq_hz
    k, c = m * wv**2, 2 * vehicle.damping * m * wv
    v = float(vehicle.speed_mm_s)
    offsets = vehicle.axle_offsets_mm()
    kn = n * np.pi / L
    two_zw, w2 = 2 * zeta * wn, wn**2

    has_ambient = np.any(np.asarray(bridge.ambient_rms_mm, dtype=float) > 0)
    ambient = _Ambient(bridge, t_end_s, np.random.default_rng(seed)) if has_ambient else None

    def make_rhs(on: np.ndarray):
        """Right side for a time piece in which the set of axles on the span (``on``) is fixed."""
        off_j = offsets[on]
        mg = m * G_MM_S2

        def rhs(t: float, y: np.ndarray) -> np.ndarray:
            q, qd, z, zd = y[:N], y[N : 2 * N], y[2 * N : 2 * N + J], y[2 * N + J :]
            qdd = -two_zw * qd - w2 * q
            zdd = np.zeros(J)
            if off_j.size:
                arg = np.outer(v * (t - vehicle.entry_s) + off_j, kn)
                phi = np.sin(arg)
                wc = phi @ q
                wcd = phi @ qd + (np.cos(arg) * (v * kn)) @ q
                spring = k * (z[on] - wc) + c * (zd[on] - wcd)
                qdd += ((mg + spring) @ phi) / M
                zdd[on] = -spring / m
            if ambient is not None:
                qdd += ambient(t)
            return np.concatenate([qd, qdd, zd, zdd])

        return rhs

    y0 = np.zeros(2 * N + 2 * J)
    x0 = -v * vehicle.entry_s + offsets
    on0 = (x0 >= 0) & (x0 <= L)
    if on0.any():  # static equilibrium of the axles already on the span
        q_static = (m * G_MM_S2 * on0 @ bridge.mode_shapes(x0)) / (M * w2)
        y0[:N] = q_static
        y0[2 * N : 2 * N + J] = bridge.mode_shapes(x0) @ q_static
    if ambient is not None:
        y0[:N] += ambient.q0
        y0[N : 2 * N] += ambient.qd0
    if initial_modal_velocity_mm_s is not None:
        qd0 = np.asarray(initial_modal_velocity_mm_s, dtype=float)
        if qd0.shape != (N,):
            raise InputError(f"initial_modal_velocity_mm_s needs {N} values, got {qd0.size}")
        y0[N : 2 * N] += qd0

    # Integrate piecewise between the instants an axle enters or leaves the span (force discontinuities).
    breaks = vehicle.entry_s + np.concatenate([-offsets / v, (L - offsets) / v])
    breaks = np.unique(breaks[(breaks > 0) & (breaks < t_end_s)])
    edges = np.concatenate([[0.0], breaks, [t_end_s]])
    max_step = 1.0 / (MAX_STEP_PER_PERIOD * float(wn.max() / (2 * np.pi)))
    ts: list[np.ndarray] = []
    interpolants: list = []
    y = y0
    for a, b in itertools.pairwise(edges):
        x_mid = v * (0.5 * (a + b) - vehicle.entry_s) + offsets
        rhs = make_rhs((x_mid >= 0.0) & (x_mid <= L))
        sol = solve_ivp(
            rhs, (a, b), y, method="DOP853", dense_output=True, rtol=rtol, atol=rtol * 1e-3, max_step=max_step
        )
        if not sol.success:
            raise RuntimeError(f"vehicle–bridge integration failed at t={sol.t[-1]:.4f} s: {sol.message}")
        ts.append(sol.sol.ts[:-1])
        interpolants.extend(sol.sol.interpolants)
        y = sol.y[:, -1]
    ts.append(np.array([t_end_s]))
    return Crossing(bridge, vehicle, float(t_end_s), int(seed), OdeSolution(np.concatenate(ts), interpolants))


# ----------------------------------------------------------------------------------------------
# Expected frequencies (Yang, Cheng & Chang 2013; ALGORITHMS §6)


def coupled_frequencies_hz(
    f_bridge_hz: float | np.ndarray,
    f_vehicle_hz: float | np.ndarray,
    mu: float | np.ndarray,
    phi2: float | np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """The two frequencies (Hz) of a sprung mass on one bridge mode, frozen at its position.

    ``mu`` = sprung mass / total span mass (the mode's modal mass is half the span's), ``phi2`` = φ² of
    the mode at the mass (for several identical axles, Σ_j φ_j² with ``mu`` per axle). Roots of
    ω⁴ − [ω_b² + ω_v²(1 + 2μφ²)]ω² + ω_b²ω_v² = 0. Returns ``(bridge, vehicle)`` branches: the bridge
    branch is the root that equals f_bridge at φ = 0 (the larger root when f_vehicle < f_bridge, the
    smaller otherwise; at f_vehicle = f_bridge the larger). Broadcasts; NaN in gives NaN out.
    """
    wb2 = (2 * np.pi * np.asarray(f_bridge_hz, dtype=float)) ** 2
    wv2 = (2 * np.pi * np.asarray(f_vehicle_hz, dtype=float)) ** 2
    a = wb2 + wv2 * (1.0 + 2.0 * np.asarray(mu, dtype=float) * np.asarray(phi2, dtype=float))
    # (a² − 4 wb² wv²) written as a difference of non-negative terms that cannot cancel badly
    disc = np.sqrt(np.maximum((wb2 - wv2) ** 2 + (a - wb2 - wv2) * (a + wb2 + wv2), 0.0))
    hi = 0.5 * (a + disc)
    with np.errstate(divide="ignore", invalid="ignore"):
        lo = np.where(hi > 0, wb2 * wv2 / hi, np.where(np.isnan(hi), np.nan, 0.0))  # ω₋²ω₊² = ω_b²ω_v²
    upper, lower = np.sqrt(hi) / (2 * np.pi), np.sqrt(lo) / (2 * np.pi)
    bridge_is_upper = np.asarray(f_vehicle_hz) <= np.asarray(f_bridge_hz)
    return np.where(bridge_is_upper, upper, lower), np.where(bridge_is_upper, lower, upper)


def mode_shapes_at(x_mm: np.ndarray, span_mm: float, modes: int, span_start_mm: float = 0.0) -> np.ndarray:
    """φ_n(x) = sin(nπ(x − x₀)/L) for n = 1..modes, 0 off the span, NaN where x is NaN;
    shape ``x.shape + (modes,)``."""
    x = np.asarray(x_mm, dtype=float)[..., None] - span_start_mm
    n = np.arange(1, modes + 1)
    phi = np.sin(np.pi * n * x / span_mm)
    return np.where((x >= 0) & (x <= span_mm), phi, np.where(np.isnan(x), np.nan, 0.0))


def expected_frequencies_hz(
    x_mm: np.ndarray,
    span_mm: float,
    bridge_freqs_hz: Sequence[float],
    vehicle_freq_hz: float,
    mass_ratio: float,
    span_start_mm: float = 0.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Bridge and vehicle frequencies (Hz) of each mode over time, for given vehicle positions.

    ``x_mm``: shape (T,) for one sprung mass (the vehicle's position along X, world mm), or (T, J) for J
    identical axles (each axle's position); NaN where the vehicle is not located (the output is NaN
    there). ``mass_ratio`` = vehicle mass / span mass; with J axles each carries ``mass_ratio/J`` and φ²
    becomes Σ_j φ_j². Each mode n is its own 2-DOF problem (:func:`coupled_frequencies_hz`); off the span
    φ = 0 and the frequencies are the uncoupled ones. Returns ``(bridge, vehicle)``, each shape (modes, T):
    row n is mode n's bridge branch, and the vehicle branch of mode n's 2-DOF problem.
    """
    x = np.asarray(x_mm, dtype=float)
    if x.ndim == 1:
        x = x[:, None]
    if x.ndim != 2:
        raise InputError(f"vehicle positions must be (T,) or (T, axles), got shape {np.shape(x_mm)}")
    fb = np.asarray(bridge_freqs_hz, dtype=float)
    phi = mode_shapes_at(x, span_mm, fb.size, span_start_mm)  # (T, J, modes)
    phi2 = np.sum(phi**2, axis=1)  # NaN if any axle is unlocated
    mu = float(mass_ratio) / x.shape[1]
    b, v = coupled_frequencies_hz(fb[None, :], float(vehicle_freq_hz), mu, phi2)
    return b.T, v.T


def constant_speed_positions_mm(
    t_s: np.ndarray, speed_mm_s: float, entry_s: float, span_start_mm: float = 0.0
) -> np.ndarray:
    """The vehicle's position (mm) on a constant-speed crossing: x₀ + v·(t − entry_s), so the vehicle
    (its midpoint) is at the span's first support at ``entry_s`` (s)."""
    return span_start_mm + speed_mm_s * (np.asarray(t_s, dtype=float) - entry_s)


def frozen_eigenfrequencies_hz(
    bridge_freqs_hz: Sequence[float],
    vehicle_freq_hz: float,
    mass_ratio: float,
    phi: np.ndarray,
) -> np.ndarray:
    """All natural frequencies (Hz, ascending) of the frozen multi-mode model: ``modes`` bridge modes
    (modal mass m_b/2 each) and J identical sprung masses (``mass_ratio/J`` of m_b each) with mode
    shapes ``phi`` (J, modes) at the axles, by ``scipy.linalg.eigh(K, M)`` (the reference for the closed
    form; ALGORITHMS §6 reports ≤ 0.3 % between them for 5 modes)."""
    from scipy.linalg import eigh

    fb = np.asarray(bridge_freqs_hz, dtype=float)
    phi = np.atleast_2d(np.asarray(phi, dtype=float))
    J, N = phi.shape
    mb = 1.0
    m = mass_ratio * mb / J
    k = m * (2 * np.pi * vehicle_freq_hz) ** 2
    Mb = 0.5 * mb
    K = np.zeros((N + J, N + J))
    K[:N, :N] = np.diag(Mb * (2 * np.pi * fb) ** 2) + k * phi.T @ phi
    K[:N, N:] = -k * phi.T
    K[N:, :N] = -k * phi
    K[N:, N:] = k * np.eye(J)
    Mm = np.diag(np.concatenate([np.full(N, Mb), np.full(J, m)]))
    w2 = eigh(K, Mm, eigvals_only=True)
    return np.sqrt(np.maximum(w2, 0.0)) / (2 * np.pi)


def model_bridge_hz(model, t_s: np.ndarray, x_mm: np.ndarray | None = None) -> np.ndarray:
    """``model_hz`` of CONTRACT §3: the bridge branch of each mode of ``model.bridge_freqs_hz`` (Hz),
    shape (modes, T), at times ``t_s`` (s).

    ``model`` has the fields of the spec's ``vbi_model`` (span_mm, span_start_mm, bridge_freqs_hz,
    vehicle_freq_hz, mass_ratio, speed_mm_s, entry_s). ``x_mm``: measured vehicle positions per sample
    (T,), or per axle (T, J), world mm, NaN where the vehicle is not located; there (or when ``x_mm`` is
    None) the constant-speed crossing of ``speed_mm_s`` and ``entry_s`` is used (one mass at the
    vehicle's midpoint), and NaN remains where neither is known.
    """
    t = np.asarray(t_s, dtype=float)
    span, x0 = float(model.span_mm), float(getattr(model, "span_start_mm", 0.0) or 0.0)
    fb, fv, mr = list(model.bridge_freqs_hz), float(model.vehicle_freq_hz), float(model.mass_ratio)
    speed = getattr(model, "speed_mm_s", None)
    if speed is not None:
        x_const = constant_speed_positions_mm(t, float(speed), float(model.entry_s or 0.0), x0)
        out = expected_frequencies_hz(x_const, span, fb, fv, mr, x0)[0]
    else:
        out = np.full((len(fb), t.size), np.nan)
    if x_mm is not None:
        x = np.asarray(x_mm, dtype=float)
        if x.shape[0] != t.size:
            raise InputError(f"vehicle positions: {x.shape[0]} samples for {t.size} times")
        measured = expected_frequencies_hz(x, span, fb, fv, mr, x0)[0]
        located = np.isfinite(measured)
        out = np.where(located, measured, out)
    return out
