"""``pipeline.vehicle``: wheel boxes → world (quadrilateral incentre), position, speed, association,
``vehicle.csv``; and both modes end to end against the synthetic truth."""

from __future__ import annotations

import json
import math
from pathlib import Path

import cv2
import numpy as np
import pytest
from scipy.signal import savgol_filter

from pipeline import vehicle as V
from pipeline.analysis import analyze, reference_maps, track_clip, world_displacement
from pipeline.detection import DEFAULT_WHEEL_MODEL
from pipeline.egomotion import FrameMaps
from pipeline.errors import SpecError
from pipeline.results import read_csv, write_result
from pipeline.spec import parse_spec
from pipeline.synth import WHEEL_IDS, load_truth
from pipeline.vbi_model import VehicleParams
from pipeline.video import probe

SPAN_MM = 3000.0
# A short clip in which the vehicle crosses the whole span: its midpoint passes X = 0 at 0.2 s, at 1.5 m/s.
CROSSING = {"duration_s": 2.6, "vehicle": VehicleParams(entry_s=0.2, speed_mm_s=1500.0)}


def _plane_homography(yaw_deg: float, pitch_deg: float, distance_mm: float, f_px: float = 1500.0):
    """World plane Z = 0 (mm) → image px of a pinhole camera looking at the origin from ``distance_mm``."""
    rvec = np.radians([pitch_deg, yaw_deg, 2.0])
    R = cv2.Rodrigues(rvec)[0]
    C = -distance_mm * R[2]  # the optical axis (R's third row) points at the origin
    K = np.array([[f_px, 0.0, 960.0], [0.0, f_px, 540.0], [0.0, 0.0, 1.0]])
    return K @ np.c_[R[:, :2], -R @ C]


def _apply(H: np.ndarray, pts: np.ndarray) -> np.ndarray:
    h = pts @ H[:, :2].T + H[:, 2]
    return h[..., :2] / h[..., 2:3]


def _circle_boxes(H: np.ndarray, centres: np.ndarray, radius: float) -> np.ndarray:
    """Exact image bounding boxes [x, y, w, h] px of world circles (dense outline)."""
    ang = np.linspace(0, 2 * np.pi, 7200, endpoint=False)
    outline = centres[:, None] + radius * np.c_[np.cos(ang), np.sin(ang)][None]
    img = _apply(H, outline.reshape(-1, 2)).reshape(outline.shape)
    lo, hi = img.min(axis=1), img.max(axis=1)
    return np.c_[lo, hi - lo]


@pytest.mark.parametrize(("yaw", "pitch", "distance"), [(10.0, -4.0, 3000.0), (35.0, 20.0, 1200.0)])
def test_quadrilateral_centre_beats_the_transformed_box_centre(yaw, pitch, distance):
    """Under an oblique view the centre of a wheel's image box is not the image of its centre; the
    incentre of the box's world quadrilateral is exact (its sides are tangent to the wheel)."""
    H = _plane_homography(yaw, pitch, distance)
    gx, gy = np.meshgrid(np.linspace(-400, 400, 5), np.linspace(-150, 150, 3))
    centres = np.c_[gx.ravel(), gy.ravel()]
    boxes = _circle_boxes(H, centres, 65.0)
    maps = FrameMaps(None, np.linalg.inv(H)[None], np.array([True]))
    quad = V.wheel_centres_world(boxes[None], maps, "incentre")[0]
    naive = V.wheel_centres_world(boxes[None], maps, "box_centre")[0]
    err_quad = np.linalg.norm(quad - centres, axis=1)
    err_naive = np.linalg.norm(naive - centres, axis=1)
    assert err_naive.min() > 0.1  # mm: the bias is real (0.2–0.3 mm at 10°/3 m, ~2 mm at 35°/1.2 m)
    assert err_quad.max() < 1e-3 and err_quad.max() < err_naive.min() / 100
    # the intersection of the quadrilateral's diagonals is the transformed box centre, exactly
    diag = V.diagonal_centre(maps.to_world(V.box_corners(boxes[None])))[0]
    np.testing.assert_allclose(diag, naive, atol=1e-9)


def test_quadrilateral_centre_is_robust_to_loose_boxes():
    """Boxes a few px too large or noisy (a detector's) keep the incentre closer than the box centre."""
    H = _plane_homography(35.0, 20.0, 1200.0)
    rng = np.random.default_rng(0)
    centres = rng.uniform([-400, -150], [400, 150], (200, 2))
    boxes = _circle_boxes(H, centres, 65.0)
    boxes[:, :2] -= 3.0
    boxes[:, 2:] += 6.0
    boxes += rng.normal(0.0, 1.0, boxes.shape)
    maps = FrameMaps(None, np.linalg.inv(H)[None], np.array([True]))
    rms = {
        m: np.sqrt(np.mean(np.sum((V.wheel_centres_world(boxes[None], maps, m)[0] - centres) ** 2, axis=1)))
        for m in ("incentre", "box_centre")
    }
    assert rms["incentre"] < 0.75 * rms["box_centre"], rms


def test_incentre_of_a_square_and_nan_handling():
    sq = np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 2.0], [0.0, 2.0]])
    np.testing.assert_allclose(V.quad_incentre(sq), [1.0, 1.0])
    np.testing.assert_allclose(V.quad_incentre(sq[::-1]), [1.0, 1.0])  # either orientation
    bad = sq.copy()
    bad[2] = np.nan
    assert np.isnan(V.quad_incentre(np.stack([sq, bad]))[1]).all()


def test_smoothed_speed_is_savitzky_golay_on_a_constant_rate_and_exact_on_varying_times():
    rng = np.random.default_rng(1)
    t = np.arange(300) / 60.0
    x = 1000.0 * t + rng.normal(0, 2.0, t.size)
    v = V.smoothed_speed(t, x, np.ones(t.size, bool), window_s=0.5)
    np.testing.assert_allclose(v, savgol_filter(x, 31, 2, deriv=1, delta=1 / 60, mode="interp"), atol=1e-6)
    tv = np.cumsum(rng.uniform(0.01, 0.03, 200))  # a phone's variable frame rate
    xq = 5.0 + 800.0 * tv - 40.0 * tv**2
    vq = V.smoothed_speed(tv, xq, np.ones(tv.size, bool), window_s=0.3)
    np.testing.assert_allclose(vq, 800.0 - 80.0 * tv, atol=1e-6)


def test_smoothed_speed_stays_within_runs_of_valid_samples():
    t = np.arange(100) / 30.0
    x = np.where(t < 1.5, 500.0 * t, 10_000.0)  # a jump after the gap must not leak into the first run
    valid = np.ones(100, bool)
    valid[45:48] = False
    valid[60:62] = False  # a run of 13 samples, and one of 2 (too short)
    valid[63:] = False
    valid[62] = True
    v = V.smoothed_speed(t, x, valid)
    np.testing.assert_allclose(v[:45], 500.0, atol=1e-6)
    assert np.isnan(v[45:48]).all() and np.isfinite(v[48:60]).all() and np.isnan(v[60:]).all()
    assert V.runs(valid) == [(0, 45), (48, 60), (62, 63)]


def test_wheel_association_keeps_wheels_apart():
    prev = np.array([[100.0, 200, 20, 20], [160, 200, 20, 20]])
    dets = np.array([[164.0, 201, 20, 20], [300, 50, 20, 20], [103, 199, 21, 20]])
    assert sorted(V.match_boxes(prev, dets, np.full(2, 10.0))) == [(0, 2), (1, 0)]
    assert V.match_boxes(prev, dets, np.full(2, 2.0)) == []  # too far: no match
    big = np.array([[101.0, 190, 40, 40]])
    assert V.match_boxes(prev[:1], big, np.full(1, 50.0)) == []  # twice the size: not that wheel
    scores = np.array([0.9, 0.95, 0.8])
    assert V.best_pair(dets, scores) == (2, 0)  # left first; the lone box at (300, 50) pairs with nothing
    assert V.best_pair(dets[1:2], scores[1:2]) is None


def _truth_boxes(truth: dict[str, np.ndarray]) -> np.ndarray:
    return np.stack([np.stack([truth[f"{w}_box_{c}_px"] for c in "xywh"], -1) for w in WHEEL_IDS], axis=1)


def _on_bridge_error(
    x_mm: np.ndarray, located: np.ndarray, truth: dict[str, np.ndarray]
) -> tuple[float, float]:
    """RMSE (% of span) of the vehicle position while it is on the bridge, and the fraction located there."""
    on = (truth["x_mm"] >= 0) & (truth["x_mm"] <= SPAN_MM)
    m = on & located
    rmse = float(np.sqrt(np.mean((x_mm[m] - truth["x_mm"][m]) ** 2))) if m.any() else np.inf
    return 100 * rmse / SPAN_MM, float(m.sum() / on.sum())


@pytest.mark.parametrize("scenario", ["static", "handheld"])
def test_truth_boxes_through_the_world_maps(clip_factory, scenario):
    """With exact boxes, the world mapping alone (lens, ego-motion, incentre) gives the wheel centres
    to well under a px, names the wheels by direction of travel, and the speed to 0.5 %."""
    d = clip_factory(scenario, **CROSSING)
    spec = parse_spec(json.loads((d / "spec.json").read_text()))
    truth = load_truth(d / "truth.csv")
    t_s, xy, valid, _, _ = track_clip(d / "clip.mp4", spec, probe(d / "clip.mp4").frames)
    maps, _ = reference_maps(spec, xy, valid)
    box = _truth_boxes(truth)
    box[~V.inside_frame(box, 640, 360)] = np.nan
    series = V.localise(t_s, V.WheelBoxes(box[:, ::-1].copy(), np.ones((len(t_s), 2), np.int8), None), maps)
    assert list(series.wheels) == ["rear", "front"]
    for w in WHEEL_IDS:
        e = series.wheels[w].x_mm - truth[f"{w}_x_mm"]
        assert np.sqrt(np.nanmean(e**2)) < 3.0  # mm (≈ 0.4 px at this clip's 7 mm/px)
    pct, frac = _on_bridge_error(series.x_mm, series.located, truth)
    assert pct < 0.1 and frac == 1.0
    s = V.summary("detect", series)
    assert abs(s["mean_speed_mm_s"] / 1500.0 - 1) < 0.005


def test_wheels_are_named_by_the_direction_of_travel(clip_factory):
    """World X mirrored (the span measured from the other support): the vehicle travels towards −X, so
    its rear wheel is now the one with the larger X."""
    d = clip_factory("static", **CROSSING)
    raw = json.loads((d / "spec.json").read_text())
    for p in raw["reference_points"]:
        p["world_mm"][0] = SPAN_MM - p["world_mm"][0]
    spec = parse_spec(raw)
    truth = load_truth(d / "truth.csv")
    t_s, xy, valid, _, _ = track_clip(d / "clip.mp4", spec, probe(d / "clip.mp4").frames)
    maps, _ = reference_maps(spec, xy, valid)
    box = _truth_boxes(truth)
    box[~V.inside_frame(box, 640, 360)] = np.nan
    series = V.localise(t_s, V.WheelBoxes(box, np.ones((len(t_s), 2), np.int8), None), maps)
    for w in WHEEL_IDS:
        e = series.wheels[w].x_mm - (SPAN_MM - truth[f"{w}_x_mm"])
        assert np.sqrt(np.nanmean(e**2)) < 3.0, w
    assert V.summary("detect", series)["mean_speed_mm_s"] < 0


def test_world_displacement_reuses_the_reference_maps(static_clip):
    spec = parse_spec(json.loads((static_clip / "spec.json").read_text()))
    _, xy, valid, _, _ = track_clip(static_clip / "clip.mp4", spec, probe(static_clip / "clip.mp4").frames)
    maps = reference_maps(spec, xy, valid)
    assert maps[0].M.shape == (len(xy), 3, 3) and maps[0].fitted.all()
    a, used_a, scale_a = world_displacement(spec, xy, valid)
    b, used_b, scale_b = world_displacement(spec, xy, valid, maps)
    assert scale_a == scale_b and (used_a == used_b).all()
    for pid in a:
        np.testing.assert_array_equal(a[pid].dy_mm, b[pid].dy_mm)
    # the bridge points mapped with the frame maps are what world_displacement gives
    nb = len(spec.bridge_points)
    w = maps[0].to_world(xy[:, :nb])
    np.testing.assert_allclose(w[:, 3, 1] - w[0, 3, 1], a["p4"].dy_mm, atol=1e-9)


def _track_spec(d, margin_px: float = 2.0) -> tuple[dict, dict[str, np.ndarray], int]:
    """The clip's spec in track mode, boxes drawn (from the truth) in the first frame where both wheels
    are wholly in view."""
    spec = json.loads((d / "spec.json").read_text())
    truth = load_truth(d / "truth.csv")
    box = _truth_boxes(truth)
    k0 = int(np.flatnonzero(V.inside_frame(box, 640, 360, margin_px).all(axis=1))[0])
    spec["vehicle"] = {
        "mode": "track",
        "frame": k0,
        "wheels": [
            {"id": w, "box_px": [round(float(v), 1) for v in box[k0, j]]} for j, w in enumerate(WHEEL_IDS)
        ],
    }
    return spec, truth, k0


@pytest.mark.parametrize("scenario", ["static", "handheld"])
def test_track_mode_end_to_end(clip_factory, tmp_path, scenario):
    """Boxes given once, followed: position ≤ 1 % of the span on the bridge, speed within 3 %."""
    d = clip_factory(scenario, **CROSSING)
    spec, truth, k0 = _track_spec(d)
    res = analyze(d / "clip.mp4", spec)
    v = res.vehicle_series
    assert not v.located[:k0].any()
    pct, frac = _on_bridge_error(v.x_mm, v.located, truth)
    assert pct <= 1.0 and frac > 0.95, (pct, frac)
    assert abs(res.vehicle["mean_speed_mm_s"] / truth["speed_mm_s"].mean() - 1) <= 0.03
    assert res.vehicle["mode"] == "track" and res.vehicle["frames_located"] == int(v.located.sum())
    assert res.timings_s["detect"] > 0
    for w in v.wheels.values():  # the image boxes ride along (the annotated video draws them)
        assert w.box_px.shape == (len(res.t_s), 4)
        assert np.isfinite(w.box_px[w.located]).all() and np.isnan(w.box_px[~w.located]).all()
    paths = write_result(res, tmp_path)
    assert (tmp_path / "vehicle.csv") in paths
    doc = json.loads((tmp_path / "result.json").read_text())
    assert doc["vehicle"] == res.vehicle
    assert set(doc["vehicle"]) == {"mode", "frames_located", "mean_speed_mm_s"}
    csv = read_csv(tmp_path / "vehicle.csv")
    header = (tmp_path / "vehicle.csv").read_text().splitlines()[0].split(",")
    assert header == ["t_s", "x_mm", "speed_mm_s", "located"] + [
        f"{w}_{c}_mm" for w in WHEEL_IDS for c in "xy"
    ]
    assert len(csv["t_s"]) == len(res.t_s)
    assert np.isnan(csv["x_mm"][~v.located]).all() and np.isfinite(csv["x_mm"][v.located]).all()
    assert (csv["located"] == v.located).all()
    # the wheel centres sit on the road line, a radius above it (Y down: −65 mm)
    assert abs(np.nanmedian(csv["rear_y_mm"]) - np.nanmedian(truth["rear_y_mm"])) < 5.0
    # the same directory analysed without a vehicle has no vehicle.csv any more
    res.vehicle_series = None
    assert (tmp_path / "vehicle.csv") not in write_result(res, tmp_path)
    assert not (tmp_path / "vehicle.csv").exists()


needs_model = pytest.mark.skipif(
    not DEFAULT_WHEEL_MODEL.is_file(), reason=f"the default wheel model is absent ({DEFAULT_WHEEL_MODEL})"
)


@needs_model
@pytest.mark.parametrize(("scenario", "every_k"), [("static", 1), ("handheld", 1), ("handheld", 5)])
def test_detect_mode_end_to_end(clip_factory, scenario, every_k):
    """Wheels detected every frame (or every 5th, followed in between): position ≤ 1 % of the span on the
    bridge, speed within 3 %, wheels named rear/front."""
    d = clip_factory(scenario, **CROSSING)
    spec = json.loads((d / "spec.json").read_text())
    spec["vehicle"] = {"mode": "detect", "every_k_frames": every_k}
    truth = load_truth(d / "truth.csv")
    res = analyze(d / "clip.mp4", spec)
    v = res.vehicle_series
    assert list(v.wheels) == ["rear", "front"]
    pct, frac = _on_bridge_error(v.x_mm, v.located, truth)
    assert pct <= 1.0 and frac > 0.9, (pct, frac)
    assert abs(res.vehicle["mean_speed_mm_s"] / truth["speed_mm_s"].mean() - 1) <= 0.03
    for w in WHEEL_IDS:
        assert np.sqrt(np.nanmean((v.wheels[w].x_mm - truth[f"{w}_x_mm"]) ** 2)) < 0.01 * SPAN_MM
    assert np.abs(v.x_mm[v.located] - truth["x_mm"][v.located]).max() < 0.02 * SPAN_MM  # off the bridge too


def test_bad_vehicle_models_are_rejected_before_work(static_clip, tmp_path):
    spec = json.loads((static_clip / "spec.json").read_text())
    spec["vehicle"] = {"mode": "detect", "model": str(tmp_path / "missing.onnx")}
    with pytest.raises(SpecError, match=r"vehicle\.model"):
        analyze(static_clip / "clip.mp4", spec)
    junk = tmp_path / "junk.onnx"
    junk.write_bytes(b"not an onnx model")
    spec["vehicle"]["model"] = str(junk)
    with pytest.raises(SpecError, match=r"vehicle\.model.*not a loadable ONNX model"):
        analyze(static_clip / "clip.mp4", spec)


def test_track_mode_before_the_spec_frame_and_summary_without_speed():
    """A vehicle never located gives frames_located 0 and no mean speed."""
    t = np.arange(10) / 30.0
    maps = FrameMaps(None, np.broadcast_to(np.eye(3), (10, 3, 3)).copy(), np.ones(10, bool))
    boxes = V.WheelBoxes(np.full((10, 1, 4), np.nan), np.zeros((10, 1), np.int8), ["a"])
    s = V.localise(t, boxes, maps)
    assert V.summary("track", s) == {"mode": "track", "frames_located": 0, "mean_speed_mm_s": None}
    assert math.isnan(s.x_mm[0]) and not s.located.any()


COCO = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "yolov8n_int8.onnx"


@pytest.mark.skipif(
    not COCO.is_file(), reason=f"real test model absent ({COCO}; see ../shared/data/README.md)"
)
def test_a_class_the_model_does_not_have_is_a_spec_error():
    spec = parse_spec(
        {
            "bridge_points": [{"id": "p", "pixel": [10, 10]}],
            "reference_points": [{"id": "a", "pixel": [0, 0], "world_mm": [0, 0]},
                                 {"id": "b", "pixel": [50, 0], "world_mm": [100, 0]}],
            "vehicle": {"mode": "detect", "model": str(COCO), "classes": ["car", "wheel"]},
        }
    )  # fmt: skip
    with pytest.raises(SpecError) as err:
        V.make_pass(spec, (360, 640))
    assert [f for f, _ in err.value.errors] == ["vehicle.classes[1]"] and "no class 'wheel'" in str(err.value)
    ok = V.make_pass(
        spec.model_copy(update={"vehicle": spec.vehicle.model_copy(update={"classes": ["car"]})}), (360, 640)
    )
    assert isinstance(ok, V.DetectPass) and ok.needs_color


def test_a_frame_whose_wheels_break_the_wheelbase_is_not_located():
    """Two wheels 400 mm apart moving at 1 m/s; in one frame one box sits on something else."""
    t = np.arange(60) / 30.0
    maps = FrameMaps(None, np.broadcast_to(np.eye(3), (60, 3, 3)).copy(), np.ones(60, bool))
    x = 1000.0 * t
    box = np.stack([np.c_[x - 265, np.full(60, -65.0), np.full((60, 2), 130.0)],
                    np.c_[x + 135, np.full(60, -65.0), np.full((60, 2), 130.0)]], axis=1)  # fmt: skip
    box[30, 1, 0] += 300.0
    s = V.localise(t, V.WheelBoxes(box, np.ones((60, 2), np.int8), None), maps)
    assert s.located.sum() == 59 and not s.located[30]
    np.testing.assert_allclose(s.x_mm[s.located], x[s.located], atol=1e-6)
    np.testing.assert_allclose(s.speed_mm_s[s.located], 1000.0, atol=1e-6)
    assert np.isnan(s.wheels["front"].x_mm[30])
