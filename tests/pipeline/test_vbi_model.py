"""The moving sprung-mass simulation: statics, free vibration, damping, gravity sign, determinism."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.errors import InputError
from pipeline.vbi_model import (
    G_MM_S2,
    BridgeParams,
    VehicleParams,
    simulate_crossing,
    static_deflection_mm,
)


def euler_bernoulli_static_mm(bridge: BridgeParams, a: float, P: float, x: np.ndarray) -> np.ndarray:
    """Exact static deflection of a simply supported Euler–Bernoulli beam under P at a (mm, down)."""
    L = bridge.span_mm
    w1 = 2 * np.pi * bridge.freqs_hz[0]
    EI = w1**2 * (bridge.mass_kg / L) * (L / np.pi) ** 4
    b = L - a
    left = P * b * x * (L**2 - b**2 - x**2) / (6 * EI * L)
    xr = L - x
    right = P * a * xr * (L**2 - a**2 - xr**2) / (6 * EI * L)
    return np.where(x <= a, left, right)


def parked(bridge: BridgeParams, x_mid_mm: float = 1500.0, **kw) -> VehicleParams:
    """A vehicle whose midpoint is at ``x_mid_mm`` at t = 0, creeping at 1 mm/s."""
    return VehicleParams(speed_mm_s=1.0, entry_s=-x_mid_mm / 1.0, **kw)


def test_modal_series_converges_to_the_influence_line():
    bridge = BridgeParams(freqs_hz=(4.7,), n_modes=80)
    x = np.linspace(0, bridge.span_mm, 61)
    for a in (400.0, 1500.0, 2300.0):
        series = static_deflection_mm(bridge, [a], [1000.0], x)
        exact = euler_bernoulli_static_mm(bridge, a, 1000.0, x)
        np.testing.assert_allclose(series, exact, rtol=0, atol=2e-6 * exact.max())


def test_vehicle_at_rest_gives_the_static_deflection():
    bridge = BridgeParams(freqs_hz=(4.7,), n_modes=8, ambient_rms_mm=0.0, damping=0.05)
    vehicle = parked(bridge, 1300.0)
    cr = simulate_crossing(bridge, vehicle, 0.3)
    t = np.array([0.0, 0.15, 0.3])
    x = np.linspace(0, bridge.span_mm, 31)
    w = cr.deflection_mm(x, t)
    P = vehicle.axle_mass_kg * G_MM_S2
    for i, ti in enumerate(t):
        axles = cr.axle_positions_mm(np.array([ti]))[0]
        exact = sum(euler_bernoulli_static_mm(bridge, a, P, x) for a in axles)
        # 8 modes of a series whose terms fall as 1/n⁴: truncation ≈ 1e-3 of the peak
        np.testing.assert_allclose(w[i], exact, atol=2e-3 * exact.max())
        # the same modes' static series: exact at t = 0 (static start), then quasi-static creeping
        series = static_deflection_mm(bridge, axles, [P, P], x)
        np.testing.assert_allclose(w[i], series, atol=1e-9 if ti == 0 else 1e-5 * series.max())
    # the sprung masses sit on the deflected road: bounce equals the road's deflection under them
    z, wc = cr.axle_bounce_mm(t), cr.contact_deflection_mm(t)
    np.testing.assert_allclose(z[0], wc[0], atol=1e-12)
    np.testing.assert_allclose(z, wc, atol=1e-3)


def test_gravity_is_downward_positive_and_the_default_peak_is_a_few_mm():
    bridge = BridgeParams(ambient_rms_mm=0.0)
    vehicle = VehicleParams()
    cr = simulate_crossing(bridge, vehicle, 5.0)
    t = np.linspace(0, 5, 501)
    mid = cr.deflection_mm([bridge.span_mm / 2], t)[:, 0]
    static = static_deflection_mm(bridge, [1300.0, 1700.0], [vehicle.axle_mass_kg * G_MM_S2] * 2, [1500.0])
    assert 5.5 < static[0] < 6.5
    assert 0.9 * static[0] < mid.max() < 1.15 * static[0]
    assert mid.min() > -0.5  # nothing lifts the beam but rebound
    before = t < vehicle.entry_s - 0.25
    assert np.all(mid[before] == 0.0)  # no ambient, no load yet: at rest
    x = cr.vehicle_x_mm(t)
    assert np.all(np.diff(x) > 0) and x[0] == pytest.approx(-1000.0)
    np.testing.assert_allclose(cr.axle_positions_mm(t).mean(axis=1), x)


@pytest.mark.parametrize("mode", [0, 1, 2])
def test_free_vibration_frequency_and_damping(mode: int):
    zeta = (0.01, 0.02, 0.03)
    bridge = BridgeParams(damping=zeta, ambient_rms_mm=0.0)
    vehicle = VehicleParams(entry_s=1e4)  # never arrives
    qd0 = np.zeros(3)
    qd0[mode] = 100.0
    cr = simulate_crossing(bridge, vehicle, 2.0, initial_modal_velocity_mm_s=qd0)
    f_n = bridge.modal_freqs_hz()[mode]
    t = np.linspace(0, 2.0, 40001)
    q = cr.modal_displacement_mm(t)
    others = np.delete(q, mode, axis=1)
    assert np.abs(others).max() == 0.0
    y = q[:, mode]
    # upward zero crossings, linearly interpolated, give the damped period
    i = np.flatnonzero((y[:-1] < 0) & (y[1:] >= 0))
    tc = t[i] - y[i] * (t[i + 1] - t[i]) / (y[i + 1] - y[i])
    f_d = (len(tc) - 1) / (tc[-1] - tc[0])
    z = zeta[mode]
    assert f_d == pytest.approx(f_n * np.sqrt(1 - z**2), rel=1e-5)
    # logarithmic decrement of the exact envelope: q = A e^{-ζωt} sin(ω_d t)
    env = y * np.exp(z * 2 * np.pi * f_n * t) / np.sin(2 * np.pi * f_d * t + 1e-300)
    ok = np.abs(np.sin(2 * np.pi * f_d * t)) > 0.5
    assert np.ptp(env[ok]) < 1e-4 * np.abs(env[ok]).mean()
    assert np.abs(env[ok]).mean() == pytest.approx(100.0 / (2 * np.pi * f_d), rel=1e-4)


def test_determinism_and_ambient():
    bridge = BridgeParams(ambient_rms_mm=0.3)
    vehicle = VehicleParams(entry_s=1e4)
    t = np.linspace(0, 3, 301)
    a = simulate_crossing(bridge, vehicle, 3.0, seed=3).deflection_mm([1125.0, 1500.0], t)
    b = simulate_crossing(bridge, vehicle, 3.0, seed=3).deflection_mm([1125.0, 1500.0], t)
    c = simulate_crossing(bridge, vehicle, 3.0, seed=4).deflection_mm([1125.0, 1500.0], t)
    np.testing.assert_array_equal(a, b)
    assert np.abs(a - c).max() > 0.05
    # the ambient state starts stationary: mode 1 is visible from t = 0, at about the requested RMS
    q1 = simulate_crossing(bridge, vehicle, 3.0, seed=3).modal_displacement_mm(t)[:, 0]
    assert 0.3 * 0.4 < q1.std() < 0.3 * 2.0
    assert np.abs(q1[:50]).max() > 0.05


def test_bad_parameters_raise_input_error():
    with pytest.raises(InputError, match="span_mm"):
        BridgeParams(span_mm=0)
    with pytest.raises(InputError, match="damping"):
        BridgeParams(damping=(0.01, 0.02))
    with pytest.raises(InputError, match="speed_mm_s"):
        VehicleParams(speed_mm_s=0)
    with pytest.raises(InputError, match="t_end_s"):
        simulate_crossing(BridgeParams(), VehicleParams(), 0.0)


def test_parked_vehicle_frequencies_match_the_two_dof_eigenproblem():
    """Yang et al. 2013 (ALGORITHMS §6) with two axles: μ per axle (m_axle/m_b) times φ₁² + φ₂²."""
    bridge = BridgeParams(ambient_rms_mm=0.0, damping=0.0)
    vehicle = VehicleParams(speed_mm_s=1e-3, entry_s=-1500.0 / 1e-3, damping=0.0)  # parked at midspan
    cr = simulate_crossing(bridge, vehicle, 8.0, initial_modal_velocity_mm_s=[100.0, 0.0, 0.0])
    fs = 400.0
    t = np.arange(0, 8.0, 1 / fs)
    q1 = cr.modal_displacement_mm(t)[:, 0]
    spec = np.abs(np.fft.rfft((q1 - q1.mean()) * np.hanning(len(q1)), 2**18))
    f = np.fft.rfftfreq(2**18, 1 / fs)
    low, high = (f > 1) & (f < 4), (f > 4) & (f < 8)
    measured = [f[low][np.argmax(spec[low])], f[high][np.argmax(spec[high])]]

    wb, wv = 2 * np.pi * 4.7, 2 * np.pi * vehicle.freq_hz
    mu_axle = vehicle.axle_mass_kg / bridge.mass_kg
    phi2 = np.sum(np.sin(np.pi * cr.axle_positions_mm(np.zeros(1))[0] / bridge.span_mm) ** 2)
    a = wb**2 + wv**2 * (1 + 2 * mu_axle * phi2)
    d = np.sqrt(a**2 - 4 * wb**2 * wv**2)
    expected = np.sqrt([(a - d) / 2, (a + d) / 2]) / (2 * np.pi)
    np.testing.assert_allclose(measured, expected, rtol=3e-3)
