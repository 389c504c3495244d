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
        fine = np.arange(0.0, scene.crossing.t_end_s, 1e-3)
        wf = scene.crossing.deflection_mm(x, fine)[:, 0]
        acc = np.gradient(np.gradient(wf, 1e-3), 1e-3) * 1e-3  # m/s²
        cols["A1[g]"] = np.interp(tv, fine, acc) / 9.80665 + rng.normal(0.0, 1e-3, ts.size)
    with path.open("w") as fh:
        fh.write(",".join(cols) + "\n")
        for row in np.stack(list(cols.values()), axis=1):
            fh.write(",".join(f"{v:.6f}" for v in row) + "\n")
    return path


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
    scene, d = scene_and_result
    csv = _sensor_csv(scene, tmp_path / "sensors.csv", accel=True)
    cmp = compare(d / "result", csv, [Pairing("p4", "LVDT1"), Pairing("p4", "A1")], f_min_hz=2.0,
                  f_max_hz=8.0)
    acc = cmp.summary()["pairs"][1]
    assert acc["kind"] == "acceleration" and acc["unit"] == "g"
    # the sensor's ridge follows the first mode (≈ 4.7 Hz, lowered by the vehicle). The vision's ridge is only
    # reported here: on this hand-held clip the camera's tremor (2–12 Hz) dominates the vision displacement
    # in the band while the bridge is at rest (measured median 6.6 Hz), so the two are not asserted to agree.
    assert 3.0 < acc["ridge_sensor_median_hz"] < 6.0
    assert acc["ridge_median_abs_diff_hz"] is not None and acc["acc_correlation"] is not None
    paths = write_comparison(cmp, tmp_path / "out")
    npz = np.load(paths[-1])
    assert npz["power_sensor"].shape == npz["power_vision"].shape == (npz["f_hz"].size, npz["t_s"].size)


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
    with pytest.raises(InputError, match="POINT=SENSOR"):
        parse_pairing("p4")
    assert parse_pairing("p4:x=LVDT1") == Pairing("p4", "LVDT1", "x")
