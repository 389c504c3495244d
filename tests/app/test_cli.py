"""``vbi`` end to end: analysis of every scenario, and every bad input answered with exit 2 and one line."""

from __future__ import annotations

import json
import math
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from pipeline.accuracy import displacement_accuracy, overall
from pipeline.results import read_csv
from pipeline.synth import load_truth

VBI = shutil.which("vbi") or ""


def vbi(*args: str) -> subprocess.CompletedProcess:
    cmd = [VBI] if VBI else [sys.executable, "-m", "app.cli"]
    return subprocess.run([*cmd, *map(str, args)], capture_output=True, text=True, timeout=600)


def _spec(clip_dir: Path) -> dict:
    return json.loads((clip_dir / "spec.json").read_text())


def _write_spec(tmp_path: Path, spec: dict | str) -> Path:
    p = tmp_path / "spec.json"
    p.write_text(spec if isinstance(spec, str) else json.dumps(spec))
    return p


def _one_line_error(proc: subprocess.CompletedProcess, *needles: str) -> None:
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert "Traceback" not in proc.stderr
    for n in needles:
        assert n in lines[0], lines[0]


# Loose bounds at this small size (640×360, 30 fps, 2 s): the benchmark measures the real targets at 1080p60.
SCENARIO_MAX_RMSE_PX = {"static": 0.15, "handheld": 0.3, "handheld_hard": 0.6, "lens": 0.3, "vfr": 0.3}


@pytest.mark.parametrize("scenario", list(SCENARIO_MAX_RMSE_PX))
def test_analyze_every_scenario(clip_factory, tmp_path, scenario):
    d = clip_factory(scenario)
    out = tmp_path / "out"
    proc = vbi("analyze", d / "clip.mp4", "--spec", d / "spec.json", "--out", out)
    assert proc.returncode == 0, proc.stderr
    assert "track" in proc.stderr  # the progress bar
    summary = json.loads((out / "result.json").read_text())
    spec = _spec(d)
    assert [p["id"] for p in summary["points"]] == [p["id"] for p in spec["bridge_points"]] + [
        p["id"] for p in spec["reference_points"]
    ]
    disp = read_csv(out / "displacement.csv")
    truth = load_truth(d / "truth.csv")
    assert len(disp["t_s"]) == summary["video"]["frames"] == len(truth["t_s"])
    assert max(abs(a - b) for a, b in zip(disp["t_s"], truth["t_s"], strict=True)) < 1e-5

    # accuracy straight from the files, against the truth
    worst = 0.0
    for p in spec["bridge_points"]:
        pid = p["id"]
        ok = disp[f"{pid}_valid"] == 1
        assert ok.mean() >= 0.98, (pid, ok.mean())
        err = (disp[f"{pid}_dx_mm"] - truth[f"{pid}_dx_mm"]) ** 2 + (
            disp[f"{pid}_dy_mm"] - truth[f"{pid}_dy_mm"]
        ) ** 2
        worst = max(worst, math.sqrt(err[ok].mean()) / summary["scale_mm_per_px"])
    assert worst <= SCENARIO_MAX_RMSE_PX[scenario], worst


def test_conventional_klt_loses_poor_feature_points(clip_factory):
    """Seed 000 Fig. 9: conventional pyramidal KLT (OpenCV's 21×21 window, 3 levels) on a thin deck with
    one-marker features follows the background around the marker instead of the marker."""
    from pipeline.analysis import analyze

    d = clip_factory("handheld")
    spec = _spec(d)
    truth = load_truth(d / "truth.csv")
    pfp = overall(displacement_accuracy(analyze(d / "clip.mp4", spec), truth))
    spec["tracking"] = {"method": "klt"}  # conventional: OpenCV's 21×21 window
    klt = overall(displacement_accuracy(analyze(d / "clip.mp4", spec), truth))
    assert pfp["rmse_px"] < 0.3
    assert klt["rmse_px"] > 5 * pfp["rmse_px"]


def test_synth_cli_writes_the_three_files(tmp_path):
    proc = vbi(
        "synth",
        "--scenario",
        "static",
        "--out",
        tmp_path,
        "--width",
        "320",
        "--height",
        "180",
        "--duration",
        "0.5",
        "--fps",
        "20",
    )
    assert proc.returncode == 0, proc.stderr
    assert {p.name for p in tmp_path.iterdir()} >= {"clip.mp4", "spec.json", "truth.csv"}


def test_synth_unknown_scenario_is_exit_2(tmp_path):
    _one_line_error(vbi("synth", "--scenario", "nope", "--out", tmp_path), "nope")


def test_demo_prints_accuracy(tmp_path):
    proc = vbi("demo", "--out", tmp_path, "--width", "480", "--height", "270", "--duration", "1.5")
    assert proc.returncode == 0, proc.stderr
    assert "RMSE mm" in proc.stdout and "all" in proc.stdout


# --- bad input: exit 2, one line naming what is wrong ---------------------------------------------


def test_text_file_named_mp4(static_clip, tmp_path):
    bad = tmp_path / "notes.mp4"
    bad.write_text("this is not a video\n" * 50)
    _one_line_error(
        vbi("analyze", bad, "--spec", static_clip / "spec.json", "--out", tmp_path / "o"), "notes.mp4"
    )


def test_empty_file(static_clip, tmp_path):
    bad = tmp_path / "empty.mp4"
    bad.write_bytes(b"")
    _one_line_error(
        vbi("analyze", bad, "--spec", static_clip / "spec.json", "--out", tmp_path / "o"), "empty.mp4"
    )


def test_truncated_clip(static_clip, tmp_path):
    data = (static_clip / "clip.mp4").read_bytes()
    bad = tmp_path / "cut.mp4"
    bad.write_bytes(data[: len(data) // 2])
    _one_line_error(
        vbi("analyze", bad, "--spec", static_clip / "spec.json", "--out", tmp_path / "o"), "cut.mp4"
    )
    assert not (tmp_path / "o" / "result.json").exists()


def test_missing_spec_file(static_clip, tmp_path):
    _one_line_error(
        vbi("analyze", static_clip / "clip.mp4", "--spec", tmp_path / "nope.json", "--out", tmp_path),
        "nope.json",
    )


def _bad_spec(static_clip, tmp_path, mutate, *needles):
    spec = _spec(static_clip)
    mutate(spec)
    p = _write_spec(tmp_path, spec)
    _one_line_error(vbi("analyze", static_clip / "clip.mp4", "--spec", p, "--out", tmp_path / "o"), *needles)


def test_unknown_field(static_clip, tmp_path):
    _bad_spec(static_clip, tmp_path, lambda s: s.update(surprise=1), "surprise")


def test_point_outside_the_frame(static_clip, tmp_path):
    def mutate(s):
        s["bridge_points"][2]["pixel"] = [5000.0, 100.0]

    _bad_spec(static_clip, tmp_path, mutate, "bridge_points[2].pixel", "outside", "640×360")


def test_one_reference_point(static_clip, tmp_path):
    _bad_spec(
        static_clip,
        tmp_path,
        lambda s: s.update(reference_points=s["reference_points"][:1]),
        "reference_points",
    )


def test_duplicate_ids(static_clip, tmp_path):
    def mutate(s):
        s["reference_points"][1]["id"] = s["bridge_points"][0]["id"]

    _bad_spec(static_clip, tmp_path, mutate, "reference_points[1].id", "duplicate")


def test_nan_coordinates(static_clip, tmp_path):
    text = json.dumps(_spec(static_clip))
    spec = json.loads(text)
    spec["bridge_points"][0]["pixel"][0] = float("nan")
    p = _write_spec(tmp_path, json.dumps(spec))  # json writes NaN, as a careless client would
    assert "NaN" in p.read_text()
    _one_line_error(
        vbi("analyze", static_clip / "clip.mp4", "--spec", p, "--out", tmp_path / "o"),
        "bridge_points[0].pixel",
    )


# --- vbi tfa: sensor records in CSV --------------------------------------------------------------


def _record(path: Path, fs: float = 200.0, seconds: float = 20.0, uneven_at: int | None = None) -> Path:
    import numpy as np

    t = np.arange(int(fs * seconds)) / fs
    if uneven_at is not None:
        t[uneven_at:] += 0.3 / fs
    acc = np.sin(2 * np.pi * (4.0 * t + 0.05 * t**2)) + 0.01 * t  # 4 → 6 Hz, with a drift
    lines = ["t_s,acc_g,note"] + [f"{a:.6f},{b:.6e},x" for a, b in zip(t, acc, strict=True)]
    path.write_text("\n".join(lines) + "\n")
    return path


def test_tfa_writes_the_spectrogram_and_result(tmp_path):
    import numpy as np

    rec = _record(tmp_path / "acc.csv")
    for rate in (["--time-column", "t_s"], ["--fs", "200"]):
        out = tmp_path / f"out{len(rate[1])}"
        proc = vbi("tfa", rec, "--column", "acc_g", *rate, "--out", out, "--f-min", "2", "--f-max", "9")
        assert proc.returncode == 0, proc.stderr
        doc = json.loads((out / "result.json").read_text())
        assert doc["source"]["fs_hz"] == pytest.approx(200.0) and doc["source"]["samples"] == 4000
        assert doc["tfa"]["method"] == "rmst" and doc["tfa"]["quasi_static_removed"]["detrend"] == "linear"
        with np.load(out / "spectrogram.npz") as z:
            assert set(z.files) == {"t_s", "f_hz", "power", "ridge_hz"}
            t, ridge = z["t_s"], z["ridge_hz"]
            assert z["power"].shape == (z["f_hz"].size, t.size)
        inner = (t > 2) & (t < 18)
        assert np.abs(ridge[inner] - (4.0 + 0.1 * t[inner])).max() < 0.1
    proc = vbi("tfa", rec, "--column", "acc_g", "--fs", "200", "--out", tmp_path / "st", "--method", "st",
               "--f-min", "2", "--f-max", "9")
    assert proc.returncode == 0, proc.stderr


def test_tfa_bad_inputs_are_exit_2_with_one_line(tmp_path):
    rec = _record(tmp_path / "acc.csv")
    out = tmp_path / "o"
    _one_line_error(vbi("tfa", rec, "--column", "nope", "--fs", "200", "--out", out), "nope", "acc_g")
    _one_line_error(vbi("tfa", rec, "--column", "note", "--fs", "200", "--out", out), "line 2", "note")
    lines = rec.read_text().splitlines()
    lines[10] = lines[10].replace(lines[10].split(",")[1], "abc")
    (tmp_path / "bad.csv").write_text("\n".join(lines) + "\n")
    _one_line_error(vbi("tfa", tmp_path / "bad.csv", "--column", "acc_g", "--fs", "200", "--out", out),
                    "line 11", "'abc'")
    _one_line_error(
        vbi("tfa", _record(tmp_path / "uneven.csv", uneven_at=100), "--column", "acc_g",
            "--time-column", "t_s", "--out", out),
        "uneven", "line 102",
    )
    _one_line_error(vbi("tfa", rec, "--column", "acc_g", "--fs", "200", "--f-max", "150", "--out", out),
                    "Nyquist", "100 Hz")
    missing = vbi("tfa", tmp_path / "missing.csv", "--column", "a", "--fs", "1", "--out", out)
    _one_line_error(missing, "missing.csv")
    assert not (out / "result.json").exists()
    both = vbi("tfa", rec, "--column", "acc_g", "--fs", "200", "--time-column", "t_s", "--out", out)
    assert both.returncode == 2 and "not allowed with" in both.stderr
