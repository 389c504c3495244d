"""``vbi calibrate`` and ``vbi compare``: files written on success; bad input: exit 2, one line, nothing
written."""

from __future__ import annotations

import json

import numpy as np
import pytest

from pipeline.synth_board import BoardConfig, default_camera, render_board
from tests.app.test_cli import _one_line_error, vbi


@pytest.fixture(scope="module")
def board_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("board")
    render_board(BoardConfig(camera=default_camera(640, 480, "pinhole")), d)
    return d


def test_calibrate_writes_the_camera_object(board_dir, tmp_path):
    out, report = tmp_path / "camera.json", tmp_path / "report.json"
    proc = vbi("calibrate", board_dir / "clip.mp4", "--board", "9x6", "--square-mm", "25", "--out", out,
               "--report", report)
    assert proc.returncode == 0, proc.stderr
    assert "RMS reprojection error" in proc.stderr and "views used: frame" in proc.stderr
    cam = json.loads(out.read_text())
    assert set(cam) == {"model", "fx", "fy", "cx", "cy", "skew", "dist"}
    truth = json.loads((board_dir / "camera.json").read_text())
    assert abs(cam["fx"] - truth["fx"]) / truth["fx"] < 0.005
    assert json.loads(report.read_text())["rms_px"] < 0.15


def test_calibrate_bad_input(board_dir, static_clip, tmp_path):
    out = tmp_path / "camera.json"
    _one_line_error(vbi("calibrate", board_dir / "clip.mp4", "--board", "7x5", "--square-mm", "25",
                        "--out", out), "no 7×5 checkerboard found", "9×6")
    _one_line_error(vbi("calibrate", static_clip / "clip.mp4", "--board", "9x6", "--square-mm", "25",
                        "--out", out), "no 9×6 checkerboard found")
    _one_line_error(vbi("calibrate", board_dir / "clip.mp4", "--board", "nine", "--square-mm", "25",
                        "--out", out), "--board")
    assert not out.exists()


def _sensor_file(result_dir, path, shift_s=0.2):
    """A 'sensor' from the result's own p1 displacement, clock shifted by ``shift_s``, 100 Hz, in µm."""
    from pipeline.results import read_csv

    d = read_csv(result_dir / "displacement.csv")
    ts = np.arange(-0.5, d["t_s"][-1] + 0.5, 0.01) + shift_s
    ok = d["p1_valid"] == 1
    x = np.interp(ts - shift_s, d["t_s"][ok], d["p1_dy_mm"][ok]) * 1000.0
    path.write_text("t_s,LVDT1[um]\n" + "".join(f"{a:.3f},{b:.3f}\n" for a, b in zip(ts, x, strict=True)))
    return path


@pytest.fixture(scope="module")
def result_dir(clip_factory, tmp_path_factory):
    d = clip_factory("handheld")
    out = tmp_path_factory.mktemp("res")
    proc = vbi("analyze", d / "clip.mp4", "--spec", d / "spec.json", "--out", out)
    assert proc.returncode == 0, proc.stderr
    return out


def test_compare_writes_comparison(result_dir, tmp_path):
    csv = _sensor_file(result_dir, tmp_path / "s.csv")
    out = tmp_path / "cmp"
    proc = vbi("compare", result_dir, csv, "--map", "p1=LVDT1", "--out", out)
    assert proc.returncode == 0, proc.stderr
    s = json.loads((out / "comparison.json").read_text())
    assert abs(s["lag_s"] - 0.2) < 0.01
    assert s["pairs"][0]["unit"] == "um" and s["pairs"][0]["rmse_mm"] < 0.05
    assert (out / "aligned.csv").is_file()


def test_compare_bad_input(result_dir, tmp_path):
    csv = _sensor_file(result_dir, tmp_path / "s.csv")
    late = _sensor_file(result_dir, tmp_path / "late.csv", shift_s=60.0)
    out = tmp_path / "cmp"
    _one_line_error(vbi("compare", result_dir, csv, "--map", "p9=LVDT1", "--out", out),
                    "'p9' names no bridge point")
    _one_line_error(vbi("compare", result_dir, csv, "--map", "p1=LVDT9", "--out", out),
                    "no sensor column 'LVDT9'")
    _one_line_error(vbi("compare", result_dir, late, "--map", "p1=LVDT1", "--out", out), "no overlap in time")
    _one_line_error(vbi("compare", result_dir, csv, "--map", "p1=LVDT1", "--kind", "LVDT1=speed",
                        "--out", out),
                    "displacement or acceleration")
    assert not out.exists()
