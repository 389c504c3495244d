"""Expected VBI frequencies (ALGORITHMS §6): the closed form against ``scipy.linalg.eigh`` (2-DOF, two
axles, 5 modes), against the moving-mass simulation, and end to end on synthetic clips."""

from __future__ import annotations

import json

import numpy as np
import pytest

from pipeline import tfa
from pipeline import vbi_model as vm
from pipeline.analysis import analyze
from pipeline.results import write_result

FB = [4.7, 19.1, 42.3, 75.2, 117.5]


def test_closed_form_equals_eigh_of_the_two_dof_problem():
    phi = np.linspace(-1.0, 1.0, 41)
    for fv in (3.0, 4.7, 7.5):
        for mu in (0.05, 0.27, 1.0):
            b, v = vm.coupled_frequencies_hz(4.7, fv, mu, phi**2)
            for i, p in enumerate(phi):
                ev = vm.frozen_eigenfrequencies_hz([4.7], fv, mu, np.array([[p]]))
                np.testing.assert_allclose(np.sort([b[i], v[i]]), ev, rtol=1e-10)
            # the bridge branch starts at f_b; ω_v·ω_b = ω_v0·ω_b0 throughout
            assert b[20] == pytest.approx(4.7, rel=1e-12) and v[20] == pytest.approx(fv, rel=1e-12)
            np.testing.assert_allclose(b * v, 4.7 * fv, rtol=1e-12)
            if fv < 4.7:
                assert np.all(b >= 4.7 - 1e-12)  # a vehicle below the bridge raises the bridge branch
            elif fv > 4.7:
                assert np.all(b <= 4.7 + 1e-12)  # and one above it lowers it (the seed's dip to 3.2 Hz)


def test_two_identical_axles_use_half_the_mass_each():
    x = np.array([[1300.0, 1700.0], [200.0, 600.0], [2900.0, 3300.0]])  # last: one axle off the span
    b, v = vm.expected_frequencies_hz(x, 3000.0, [4.7], 3.0, 0.27)
    for i in range(len(x)):
        phi = vm.mode_shapes_at(x[i], 3000.0, 1)  # (2, 1)
        ev = vm.frozen_eigenfrequencies_hz([4.7], 3.0, 0.27, phi)  # 3 DOF: the third is f_v exactly
        np.testing.assert_allclose(ev, np.sort([v[0, i], 3.0, b[0, i]]), rtol=1e-10)


def test_closed_form_against_a_five_mode_model():
    xs = np.linspace(0.0, 3000.0, 31)
    worst = 0.0
    for axles in ([0.0], [-200.0, 200.0]):
        x = xs[:, None] + np.array(axles)[None, :]
        b, _ = vm.expected_frequencies_hz(x, 3000.0, FB, 3.0, 0.27)
        for i in range(len(xs)):
            ev = vm.frozen_eigenfrequencies_hz(FB, 3.0, 0.27, vm.mode_shapes_at(x[i], 3000.0, 5))
            for n in (0, 1):  # modes 1 and 2: the eigenvalue nearest each closed-form bridge branch
                near = ev[np.argmin(np.abs(ev - b[n, i]))]
                worst = max(worst, abs(near - b[n, i]) / near)
    assert worst <= 3e-3  # ALGORITHMS §6: ≤ 0.3 %


def test_positions_off_the_span_and_unlocated():
    x = np.array([-500.0, np.nan, 1500.0, 3500.0])
    b, v = vm.expected_frequencies_hz(x, 3000.0, [4.7, 19.1], 3.0, 0.27)
    np.testing.assert_allclose(b[:, [0, 3]], [[4.7, 4.7], [19.1, 19.1]])
    assert np.isnan(b[:, 1]).all() and np.isnan(v[:, 1]).all()
    assert b[0, 2] > 4.7 and b[1, 2] == pytest.approx(19.1)  # mode 2 has a node at midspan


class _Model:
    span_mm, span_start_mm, bridge_freqs_hz = 3000.0, 100.0, [4.7, 19.1]
    vehicle_freq_hz, mass_ratio, speed_mm_s, entry_s = 3.0, 0.27, 1000.0, 1.0


def test_model_hz_uses_measured_positions_where_located():
    t = np.linspace(0.0, 5.0, 11)
    const = vm.model_bridge_hz(_Model, t)
    x_const = vm.constant_speed_positions_mm(t, 1000.0, 1.0, 100.0)
    np.testing.assert_allclose(
        const, vm.expected_frequencies_hz(x_const, 3000.0, [4.7, 19.1], 3.0, 0.27, 100.0)[0]
    )
    measured = np.full(t.size, np.nan)
    measured[4] = 100.0 + 1500.0  # located once, at midspan
    m = vm.model_bridge_hz(_Model, t, measured)
    assert m[0, 4] == pytest.approx(vm.coupled_frequencies_hz(4.7, 3.0, 0.27, 1.0)[0])
    np.testing.assert_allclose(np.delete(m, 4, axis=1), np.delete(const, 4, axis=1))

    class NoSpeed(_Model):
        speed_mm_s = None

    assert np.isnan(vm.model_bridge_hz(NoSpeed, t)).all()
    assert np.isfinite(vm.model_bridge_hz(NoSpeed, t, measured)[:, 4]).all()


def test_simulated_crossing_follows_the_closed_form():
    """The moving two-axle simulation behind ``synth`` and the closed form agree: free vibration of mode 1
    (no ambient forcing, no damping) during a 1 m/s crossing has the closed-form frequency at every instant
    (the Hilbert instantaneous frequency is independent of any window)."""
    from scipy.signal import butter, hilbert, sosfiltfilt

    bridge = vm.BridgeParams(ambient_rms_mm=0.0, damping=0.0)
    vehicle = vm.VehicleParams(damping=0.0)
    cr = vm.simulate_crossing(bridge, vehicle, 5.0, initial_modal_velocity_mm_s=[300.0, 0.0, 0.0])
    fs = 200.0
    t = np.arange(0.0, 5.0, 1 / fs)
    q1 = cr.modal_displacement_mm(t)[:, 0]
    q1b = sosfiltfilt(butter(4, [4.0, 7.0], "bandpass", fs=fs, output="sos"), q1)
    inst = np.gradient(np.unwrap(np.angle(hilbert(q1b))), t) / (2 * np.pi)
    model, _ = vm.expected_frequencies_hz(cr.axle_positions_mm(t), 3000.0, bridge.modal_freqs_hz(), 3.0, 0.27)
    x = cr.vehicle_x_mm(t)
    on = (x >= 0) & (x <= 3000)
    rel = np.abs(inst - model[0])[on] / model[0][on]
    assert np.median(rel) < 3e-3 and np.percentile(rel, 90) < 1e-2
    assert model[0][on].max() == pytest.approx(5.37, abs=0.01)  # 4.7 Hz rises by 14 % (f_v = 3 Hz below)


# --- end to end on synthetic clips ------------------------------------------------------------------

E2E = {"static": 0.03, "handheld": 0.05}


@pytest.mark.parametrize("scenario", list(E2E))
def test_ridge_follows_the_closed_form_on_synthetic_clips(clip_factory, tmp_path, scenario):
    """``analyze`` with ``tfa`` (RMST, auto window) on the midspan point of a 6 s clip: the ridge of the
    bridge's first mode follows ``model_hz`` (the constant-speed crossing of the clip's ``vbi_model``)
    while the vehicle is on the span."""
    d = clip_factory(scenario, duration_s=6.0)
    spec = json.loads((d / "spec.json").read_text())
    spec["tfa"] = {"signal": "p4", "method": "rmst", "f_min_hz": 3.0, "f_max_hz": 7.0}
    res = analyze(d / "clip.mp4", spec)
    out = tmp_path / "out"
    write_result(res, out)
    doc = json.loads((out / "result.json").read_text())
    assert doc["tfa"]["signal"] == "p4" and doc["tfa"]["quasi_static_removed"]["highpass_hz"] == 1.5
    assert doc["tfa"]["params"] == "auto" and set(doc["tfa"]["window"]) == {"alpha", "beta", "gamma"}
    with np.load(out / "spectrogram.npz") as z:
        t_s, ridge_hz, model_hz = z["t_s"], z["ridge_hz"], z["model_hz"]
        assert z["power"].shape == (z["f_hz"].size, t_s.size)
        assert z["f_hz"].min() >= 3.0 - 1e-9 and z["f_hz"].max() <= 7.0 + 1e-9
    assert model_hz.shape == (len(spec["vbi_model"]["bridge_freqs_hz"]), t_s.size)
    vm_spec = spec["vbi_model"]
    x = vm_spec["speed_mm_s"] * (t_s - vm_spec["entry_s"])
    on = (x >= 0) & (x <= vm_spec["span_mm"])
    rel = np.abs(ridge_hz - model_hz[0])[on] / model_hz[0][on]
    assert np.median(rel) <= E2E[scenario], np.median(rel)
    assert tfa.renyi_entropy(np.ones(4)) == 2.0  # (the public concentration measure, for the record)
