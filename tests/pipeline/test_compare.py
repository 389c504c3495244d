"""Validation against contact sensors on synthetic truth (issue 7): lag, RMSE, accelerometer ridges, bad
input."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from pipeline import synth
from pipeline.analysis import analyze
from pipeline.compare import Pairing, compare, parse_pairing, write_comparison
from pipeline.errors import InputError
from pipeline.results import read_csv, write_result

LAG_S = 0.3137  # sensor time = vision time + lag
FS_HZ = 100.0
NOISE_MM = 0.005
OFFSET_MM = 2.5  # the LVDT's zero


@pytest.fixture(scope="module")
def scene_and_result(tmp_path_factory):
    """A 5 s hand-held clip (640×360, 30 fps) analysed; the bridge is at rest until the vehicle enters at
    1 s (no ambient vibration), so the sensor can start before the clip does."""
    d = tmp_path_factory.mktemp("cmp")
    cfg = synth.scenario_config("handheld", width=640, height=360, fps=30.0, duration_s=5.0, seed=1,
                                bridge={"ambient_rms_mm": 0.0})
    synth.render(cfg, d / "clip")
    result = analyze(d / "clip" / "clip.mp4", json.loads((d / "clip" / "spec.json").read_text()))
    write_result(result, d / "result")
    return synth.Scene(cfg, textures=False), d


def _sensor_csv(scene, path: Path, point: int = 3, *, t_from: float = -0.5, t_to: float = 5.6,
                accel: bool = False) -> Path:
    """An LVDT (and optionally an accelerometer) at bridge point p<point+1>, from the simulation, on the
    sensor's clock (100 Hz, shifted by LAG_S, with noise and a zero offset)."""
    ts = np.arange(t_from, t_to, 1.0 / FS_HZ)
    tv = np.clip(ts - LAG_S, 0.0, scene.crossing.t_end_s)
    x = np.array([scene.marker_x[point]])
    w = scene.crossing.deflection_mm(x, tv)[:, 0] - scene.crossing.deflection_mm(x, np.zeros(1))[0, 0]
    rng = np.random.default_rng(0)
    lvdt = w + OFFSET_MM + rng.normal(0.0, NOISE_MM, ts.size)
    cols = {"time[s]": ts, "LVDT1[mm]": lvdt}
    if accel:
        cols["A1[g]"] = _true_acceleration_m_s2(scene, point, tv) / 9.80665 + rng.normal(0.0, 1e-3, ts.size)
    with path.open("w") as fh:
        fh.write(",".join(cols) + "\n")
        for row in np.stack(list(cols.values()), axis=1):
            fh.write(",".join(f"{v:.6f}" for v in row) + "\n")
    return path


def _true_acceleration_m_s2(scene, point: int, t_vision: np.ndarray) -> np.ndarray:
    """The simulated vertical acceleration of bridge point p<point+1> at vision times ``t_vision`` (inside
    the simulation), m/s²: the derivative of the simulated modal velocities (the ODE's own states, ambient
    forcing included, the motion the clip shows) on a 1 ms grid, interpolated."""
    cr = scene.crossing
    fine = np.arange(0.0, cr.t_end_s, 1e-3)
    v = cr.modal_velocity_mm_s(fine) @ cr.bridge.mode_shapes(np.array([scene.marker_x[point]]))[0]
    return np.interp(t_vision, fine, np.gradient(v, 1e-3)) * 1e-3


def test_lag_and_rmse_against_the_truth(scene_and_result, tmp_path):
    scene, d = scene_and_result
    csv = _sensor_csv(scene, tmp_path / "sensors.csv")
    cmp = compare(d / "result", csv, [Pairing("p4", "LVDT1")])
    assert abs(cmp.lag.lag_s - LAG_S) <= 1.0 / FS_HZ, cmp.lag
    pair = cmp.summary()["pairs"][0]
    disp = read_csv(d / "result" / "displacement.csv")
    truth = synth.load_truth(d / "clip" / "truth.csv")
    ok = disp["p4_valid"] == 1
    direct = float(np.sqrt(np.mean((disp["p4_dy_mm"][ok] - truth["p4_dy_mm"][ok]) ** 2)))
    assert pair["samples"] == int(ok.sum())
    assert abs(pair["rmse_mm"] - direct) <= 0.01 * direct, (pair["rmse_mm"], direct)
    assert pair["correlation"] > 0.95
    assert abs(pair["sensor_offset_mm"] - OFFSET_MM) < 0.05
    paths = write_comparison(cmp, tmp_path / "out")
    assert [p.name for p in paths] == ["comparison.json", "aligned.csv"]
    saved = json.loads(paths[0].read_text())
    assert saved["lag_s"] == pytest.approx(cmp.lag.lag_s, abs=1e-6)
    aligned = read_csv(paths[1])
    assert set(aligned) == {"t_s", "t_sensor_s", "p4_dy_mm", "LVDT1_mm"}


def test_accelerometer_ridges(scene_and_result, tmp_path):
    """Hand-held, no ambient vibration: the bridge is at rest until the vehicle enters (0.8 s, its front
    axle). Only the columns where the sensor shows the bridge vibrating are compared; there the sensor's
    ridge follows the first mode, while the vision's follows it only where the bridge's vibration dominates
    the camera's tremor residual (the entry and exit transients)."""
    scene, d = scene_and_result
    csv = _sensor_csv(scene, tmp_path / "sensors.csv", accel=True)
    pairs = [Pairing("p4", "LVDT1"), Pairing("p4", "A1")]
    cmp = compare(d / "result", csv, pairs, f_min_hz=2.0, f_max_hz=8.0)
    acc = cmp.summary()["pairs"][1]
    assert acc["kind"] == "acceleration" and acc["unit"] == "g"
    assert acc["ridge_range_db"] == 20.0 and "20 dB" in acc["ridge_rule"]
    # the sensor's noise-only columns before the vehicle enters are not compared (measured: from 0.87 s,
    # 106 of 150 columns, 3.53 s)
    first, last = acc["ridge_compared_span_s"]
    assert 0.7 < first < 1.2 and last > 4.3, acc["ridge_compared_span_s"]
    assert 0.55 < acc["ridge_compared_fraction"] < 0.85
    assert acc["ridge_compared_columns"] == round(acc["ridge_compared_fraction"] * acc["columns"])
    assert acc["ridge_compared_s"] == pytest.approx(acc["ridge_compared_columns"] / 30.0, abs=1e-4)
    # the sensor's ridge follows the first mode (4.7 Hz, 4.5–5.3 Hz with the vehicle on: measured median
    # 4.85 Hz over the compared columns)
    assert 4.5 < acc["ridge_sensor_median_hz"] < 5.3
    # The vision's ridge over those columns is only reported: in the quiet middle of the crossing the
    # camera's tremor residual (2–12 Hz) dominates the vision's displacement in the band (measured median
    # |Δ| 0.76 Hz; over all columns 1.58 Hz, the vision's median 6.58 Hz, kept under ridge_all_columns).
    assert acc["ridge_median_abs_diff_hz"] is not None and acc["acc_correlation"] is not None
    assert set(acc["ridge_all_columns"]) == {"sensor_median_hz", "vision_median_hz", "median_abs_diff_hz",
                                             "rms_diff_hz", "max_abs_diff_hz"}
    # Where the bridge vibrates strongly (within 6 dB of the sensor's strongest column: the vehicle's entry
    # and exit), the vision's ridge does follow the sensor's (measured: 22 % of the columns, median |Δ|
    # 0.16 Hz, RMS 0.23 Hz; the tremor's line would be ≈ 1.5 Hz away).
    strong = compare(d / "result", csv, pairs, f_min_hz=2.0, f_max_hz=8.0, ridge_range_db=6.0)
    st = strong.summary()["pairs"][1]
    assert 0.15 < st["ridge_compared_fraction"] < 0.35
    assert st["ridge_median_abs_diff_hz"] < 0.3 and st["ridge_rms_diff_hz"] < 0.4, st
    paths = write_comparison(cmp, tmp_path / "out")
    npz = np.load(paths[-1])
    assert npz["power_sensor"].shape == npz["power_vision"].shape == (npz["f_hz"].size, npz["t_s"].size)
    assert npz["ridge_compared"].dtype == bool
    assert int(npz["ridge_compared"].sum()) == acc["ridge_compared_columns"]
    assert npz["sensor_band_power"].shape == npz["t_s"].shape


# A tripod clip with the bridge's ambient vibration on (the default 0.25 mm RMS of mode 1), so that the
# bridge vibrates throughout, and an accelerometer of its own, at another rate, lag and noise than the
# hand-held test's.
AMB_FS_HZ = 256.0
AMB_LAG_S = -0.2471
AMB_NOISE_G = 2e-3
AMB_DURATION_S = 5.0


@pytest.fixture(scope="module")
def ambient_result(tmp_path_factory):
    """A 5 s tripod clip (640×360, 30 fps, ``static`` scenario, ambient vibration on) analysed, and an
    accelerometer at p4 (256 Hz, sensor time = vision time − 0.2471 s, noise 2 mg RMS) made from the same
    simulation, inside the simulated span."""
    d = tmp_path_factory.mktemp("cmp_ambient")
    cfg = synth.scenario_config("static", width=640, height=360, fps=30.0, duration_s=AMB_DURATION_S, seed=1)
    assert cfg.bridge.ambient_rms_mm > 0
    synth.render(cfg, d / "clip")
    result = analyze(d / "clip" / "clip.mp4", json.loads((d / "clip" / "spec.json").read_text()))
    write_result(result, d / "result")
    scene = synth.Scene(cfg, textures=False)
    ts = np.arange(AMB_LAG_S + 0.02, AMB_LAG_S + scene.crossing.t_end_s - 0.02, 1.0 / AMB_FS_HZ)
    rng = np.random.default_rng(7)
    acc = _true_acceleration_m_s2(scene, 3, ts - AMB_LAG_S) + rng.normal(0.0, AMB_NOISE_G * 9.80665, ts.size)
    csv = d / "accelerometer.csv"
    with csv.open("w") as fh:
        fh.write("time[s],ACC[m/s^2]\n")
        fh.writelines(f"{t:.6f},{a:.6f}\n" for t, a in zip(ts, acc, strict=True))
    return d, csv


def test_accelerometer_ridges_agree_on_a_vibrating_bridge(ambient_result):
    """Seed 000 Fig. 17 on synthetic truth: the vision sees the same motion the accelerometer feels, so
    the two spectrograms' ridges must coincide over the columns compared, and these must cover the
    crossing."""
    d, csv = ambient_result
    cmp = compare(d / "result", csv, [Pairing("p4", "ACC")], f_min_hz=2.0, f_max_hz=8.0)
    # the lag from the accelerations alone (measured error 2.5 ms)
    assert abs(cmp.lag.lag_s - AMB_LAG_S) <= 1.0 / AMB_FS_HZ, cmp.lag
    acc = cmp.summary()["pairs"][0]
    assert acc["kind"] == "acceleration" and acc["unit"] == "m/s^2"
    # compared: every column (measured: the weakest is 15.5 dB below the strongest), so all of the crossing
    # (the vehicle on the span from 0.8 s, its front axle entering, to 4.2 s, its rear axle leaving)
    c = cmp.pairs[0]
    on = (c.t_s >= 0.8) & (c.t_s <= 4.2)
    assert c.ridge_compared[on].mean() >= 0.9
    assert acc["ridge_compared_fraction"] >= 0.9 and acc["ridge_compared_s"] >= 4.0
    # the first mode, raised by the coupling with the vehicle's 3 Hz suspension while on the span
    assert 4.4 < acc["ridge_sensor_median_hz"] < 5.2
    # the ridges agree (measured: median |Δ| 0.04 Hz, RMS 0.12 Hz, medians 4.86 Hz (sensor) and 4.83 Hz
    # (vision); the first mode's line is 0.3 Hz wide here (the window's frequency σ))
    assert acc["ridge_median_abs_diff_hz"] <= 0.1, acc
    assert acc["ridge_rms_diff_hz"] <= 0.3, acc
    assert abs(acc["ridge_vision_median_hz"] - acc["ridge_sensor_median_hz"]) <= 0.1, acc
    assert acc["acc_correlation"] > 0.8


def test_accelerometer_ridges_detect_a_wrong_frequency(ambient_result, tmp_path):
    """The bounds above fail when the two do not see the same modal line: an accelerometer whose record
    runs 10 % slow (every frequency × 0.9, the first mode ≈ 0.48 Hz lower) against the same clip."""
    d, _ = ambient_result
    cfg = synth.scenario_config("static", width=640, height=360, fps=30.0, duration_s=AMB_DURATION_S, seed=1)
    scene = synth.Scene(cfg, textures=False)
    tv = np.arange(0.02, scene.crossing.t_end_s - 0.02, 1.0 / AMB_FS_HZ)
    acc = _true_acceleration_m_s2(scene, 3, 0.9 * tv) * 0.81  # a(0.9 t)·0.9²: the same motion, slower
    csv = tmp_path / "slow.csv"
    with csv.open("w") as fh:
        fh.write("time[s],ACC[m/s^2]\n")
        fh.writelines(f"{t + AMB_LAG_S:.6f},{a:.6f}\n" for t, a in zip(tv, acc, strict=True))
    pair = compare(d / "result", csv, [Pairing("p4", "ACC")], lag_s=AMB_LAG_S, f_min_hz=2.0,
                   f_max_hz=8.0).summary()["pairs"][0]
    # measured: median |Δ| 0.45 Hz, medians 4.42 Hz (sensor) and 4.77 Hz (vision); a record 5 % slow gives
    # a median |Δ| of 0.21 Hz, also above the 0.1 Hz bound of the test above
    assert pair["ridge_median_abs_diff_hz"] > 0.3, pair
    assert pair["ridge_sensor_median_hz"] < pair["ridge_vision_median_hz"] - 0.2, pair


def test_bad_input(scene_and_result, tmp_path):
    scene, d = scene_and_result
    good = _sensor_csv(scene, tmp_path / "good.csv")
    late = _sensor_csv(scene, tmp_path / "late.csv", t_from=20.0, t_to=30.0)
    with pytest.raises(InputError, match="no overlap in time"):
        compare(d / "result", late, [Pairing("p4", "LVDT1")])
    with pytest.raises(InputError, match="'p9' names no bridge point"):
        compare(d / "result", good, [Pairing("p9", "LVDT1")])
    with pytest.raises(InputError, match="'s1' is a reference point"):
        compare(d / "result", good, [Pairing("s1", "LVDT1")])
    with pytest.raises(InputError, match="no sensor column 'LVDT7'"):
        compare(d / "result", good, [Pairing("p4", "LVDT7")])
    bad = tmp_path / "bad.csv"
    lines = good.read_text().splitlines()
    lines[5] = lines[5].split(",")[0] + ",n/a"
    bad.write_text("\n".join(lines) + "\n")
    with pytest.raises(InputError, match=r"bad.csv: line 6, column 'LVDT1\[mm\]': 'n/a' is not a number"):
        compare(d / "result", bad, [Pairing("p4", "LVDT1")])
    with pytest.raises(InputError, match="unknown unit 'furlong'"):
        compare(d / "result", good, [Pairing("p4", "LVDT1")], units={"LVDT1": "furlong"})
    with pytest.raises(InputError, match=r"no result\.json"):
        compare(tmp_path, good, [Pairing("p4", "LVDT1")])
    with pytest.raises(InputError, match="ridges' range must be a positive number of dB"):
        compare(d / "result", good, [Pairing("p4", "LVDT1")], ridge_range_db=0.0)
    with pytest.raises(InputError, match="POINT=SENSOR"):
        parse_pairing("p4")
    assert parse_pairing("p4:x=LVDT1") == Pairing("p4", "LVDT1", "x")
