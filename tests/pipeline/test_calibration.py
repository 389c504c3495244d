"""Camera calibration on synthetic checkerboard clips with known lenses (issue 7)."""

from __future__ import annotations

import copy
import json

import cv2
import numpy as np
import pytest

from pipeline import synth
from pipeline.accuracy import displacement_accuracy, overall
from pipeline.analysis import analyze
from pipeline.calibration import calibrate, detect_board, parse_board, undistortion_error_px
from pipeline.errors import Cancelled, InputError
from pipeline.spec import parse_spec
from pipeline.synth_board import BoardConfig, default_camera, render_board
from pipeline.video import iter_frames

BOARD = (9, 6)
SQUARE_MM = 25.0


@pytest.fixture(scope="module")
def board_clip(tmp_path_factory):
    """``board_clip(model) -> (clip dir, true camera)``: 640×480, 6 s at 30 fps, rendered once."""
    cache: dict[str, tuple] = {}

    def make(model: str):
        if model not in cache:
            d = tmp_path_factory.mktemp(f"board_{model}")
            cfg = BoardConfig(camera=default_camera(640, 480, model), duration_s=6.0)
            render_board(cfg, d)
            cache[model] = (d, cfg.true_camera())
        return cache[model]

    return make


def _rel_errors(cam: dict, truth: dict) -> dict[str, float]:
    return {k: abs(cam[k] - truth[k]) / truth[k] for k in ("fx", "fy", "cx", "cy")}


def test_pinhole_lens_recovered(board_clip):
    d, truth = board_clip("pinhole")
    progress: list[tuple[str, float]] = []
    cal = calibrate(d / "clip.mp4", BOARD, SQUARE_MM, on_progress=lambda st, f: progress.append((st, f)))
    stages = [st for st, _ in progress]
    assert stages[0] == "read" and stages[-1] == "done" and {"detect", "solve"} <= set(stages)
    fractions = [f for _, f in progress]
    assert fractions == sorted(fractions) and fractions[-1] == 1.0
    errs = _rel_errors(cal.camera, truth)
    assert max(errs.values()) <= 0.005, errs
    e = undistortion_error_px(cal.camera, truth, cal.image_size)
    assert e.max() <= 0.1, (e.max(), np.sqrt(np.mean(e**2)))
    assert cal.rms_px < 0.15
    assert cal.coverage == 1.0 and all(cal.corner_coverage)
    assert cal.warnings == []
    assert len(cal.views) >= 20
    # the output is exactly the spec's camera object: it drops into a job spec
    spec = _a_spec()
    spec["camera"] = cal.camera
    assert parse_spec(spec).camera.model_dump(mode="json") == cal.camera


def _a_spec() -> dict:
    return {
        "bridge_points": [{"id": "p1", "pixel": [100.0, 100.0]}],
        "reference_points": [{"id": "s1", "pixel": [10.0, 10.0], "world_mm": [0, 0]},
                             {"id": "s2", "pixel": [200.0, 10.0], "world_mm": [1000, 0]}],
    }


def test_fisheye_lens_recovered(board_clip):
    d, truth = board_clip("fisheye")
    cal = calibrate(d / "clip.mp4", BOARD, SQUARE_MM, model="fisheye")
    assert cal.camera["model"] == "fisheye" and len(cal.camera["dist"]) == 4
    errs = _rel_errors(cal.camera, truth)
    assert max(errs.values()) <= 0.005, errs
    e = undistortion_error_px(cal.camera, truth, cal.image_size)
    assert e.max() <= 0.1, (e.max(), np.sqrt(np.mean(e**2)))
    assert parse_spec({**_a_spec(), "camera": cal.camera}).camera.model == "fisheye"


def test_image_folder(board_clip, tmp_path):
    d, truth = board_clip("pinhole")
    for f in iter_frames(d / "clip.mp4"):
        if f.index % 3 == 0:
            cv2.imwrite(str(tmp_path / f"img_{f.index:03d}.png"), f.gray)
    cal = calibrate(tmp_path, BOARD, SQUARE_MM)
    assert cal.views[0].name.startswith("img_") and cal.views[0].t_s is None
    assert max(_rel_errors(cal.camera, truth).values()) <= 0.005


def test_cancel(board_clip):
    d, _ = board_clip("pinhole")
    polls = []

    def should_cancel() -> bool:
        polls.append(1)
        return len(polls) > 20

    with pytest.raises(Cancelled, match="calibration cancelled while it was at read"):
        calibrate(d / "clip.mp4", BOARD, SQUARE_MM, should_cancel=should_cancel)


def test_too_few_views(board_clip, tmp_path):
    d, _ = board_clip("pinhole")
    for f in iter_frames(d / "clip.mp4"):
        if f.index in (0, 30, 60):
            cv2.imwrite(str(tmp_path / f"img_{f.index:03d}.png"), f.gray)
    with pytest.raises(InputError, match="only 3 usable views of the 9×6 board"):
        calibrate(tmp_path, BOARD, SQUARE_MM)


def test_board_size_mismatch(board_clip):
    d, _ = board_clip("pinhole")
    with pytest.raises(InputError, match=r"no 7×5 checkerboard found, but a board with 9×6 inner corners"):
        calibrate(d / "clip.mp4", (7, 5), SQUARE_MM)


def test_no_board(static_clip):
    with pytest.raises(InputError, match=r"no 9×6 checkerboard found in 12 of its"):
        calibrate(static_clip / "clip.mp4", BOARD, SQUARE_MM)


def test_bad_arguments(tmp_path):
    with pytest.raises(InputError, match="COLSxROWS"):
        parse_board("nine by six")
    with pytest.raises(InputError, match="at least 2×2"):
        parse_board("1x6")
    assert parse_board("9x6") == parse_board("9×6") == (9, 6)
    with pytest.raises(InputError, match="no such file or folder"):
        calibrate(tmp_path / "nope.mp4", BOARD, SQUARE_MM)
    with pytest.raises(InputError, match="no images"):
        calibrate(tmp_path, BOARD, SQUARE_MM)
    with pytest.raises(InputError, match="square-mm"):
        calibrate(tmp_path, BOARD, -1.0)


def test_lens_scenario_as_accurate_with_the_calibrated_camera(clip_factory, tmp_path):
    """The ``lens`` scenario analysed with the calibrated profile: RMSE within 10 % of the true camera's."""
    d = clip_factory("lens")
    base = json.loads((d / "spec.json").read_text())
    true_cam = base["camera"]
    cfg = BoardConfig(width=640, height=360, camera=true_cam)
    render_board(cfg, tmp_path / "board")
    cal = calibrate(tmp_path / "board" / "clip.mp4", cfg.board, cfg.square_mm)
    truth = synth.load_truth(d / "truth.csv")
    rmse = {}
    for label, cam in (("true", true_cam), ("calibrated", cal.camera)):
        spec = copy.deepcopy(base)
        spec["camera"] = cam
        rmse[label] = overall(displacement_accuracy(analyze(d / "clip.mp4", spec), truth))["rmse_mm"]
    assert rmse["calibrated"] <= 1.10 * rmse["true"], rmse


def test_x_junction_fit_removes_the_subpix_bias():
    """On exact renders (1 px blur, 1.5 DN noise, no codec) the X-junction fit puts the corners ≤ 0.02 px
    RMS from the truth, where ``cornerSubPix`` alone leaves ~0.04 px (its bilinear window's bias)."""
    from pipeline.camera import Camera
    from pipeline.synth_board import _Rays, board_corners_mm, board_poses, render_board_frame

    cfg = BoardConfig(width=640, height=360, camera=default_camera(640, 360, "pinhole"))
    cam = Camera.from_spec(cfg.true_camera())
    rays = _Rays(cfg, cam)
    _, R, T = board_poses(cfg)
    obj = board_corners_mm(cfg.board, cfg.square_mm)
    rng = np.random.default_rng(0)
    err = {"xjunction": [], "subpix": []}
    for k in range(0, len(R), 9):
        gray = render_board_frame(cfg, rays, R[k], T[k], rng)
        X = obj @ R[k].T + T[k]
        truth = cam.distort_px(X[:, :2] / X[:, 2:3] @ cam.K[:2, :2].T + cam.K[:2, 2])
        for how in err:
            c = detect_board(gray, BOARD, refine=how)
            assert c is not None
            if np.abs(c - truth).mean() > 5:  # SB may number the corners from the other end
                c = c[::-1]
            err[how].append(np.linalg.norm(c - truth, axis=1))
    rms = {k: float(np.sqrt(np.mean(np.concatenate(v) ** 2))) for k, v in err.items()}
    assert rms["xjunction"] <= 0.02, rms
    assert rms["subpix"] >= 2 * rms["xjunction"], rms
