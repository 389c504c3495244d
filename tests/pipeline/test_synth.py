"""Synthetic clips: exact truth, exact times, determinism, the scenarios' camera motion and lens."""

from __future__ import annotations

import json
from pathlib import Path

import av
import cv2
import numpy as np
import pytest

from pipeline.errors import InputError
from pipeline.synth import (
    BRIDGE_IDS,
    REFERENCE_IDS,
    SCENARIOS,
    WHEEL_IDS,
    Scene,
    frame_motion_px,
    load_truth,
    reference_world_mm,
    render,
    scenario_config,
)

SMALL = {"width": 640, "height": 360, "fps": 30.0, "duration_s": 2.0}


def decode(path: Path) -> tuple[np.ndarray, list[np.ndarray]]:
    """Times (s, from the first frame) and gray frames of a clip."""
    times, grays = [], []
    with av.open(str(path)) as container:
        for frame in container.decode(video=0):
            times.append(frame.time)
            grays.append(frame.to_ndarray(format="gray"))
    return np.asarray(times) - times[0], grays


def dot_measure(gray: np.ndarray, x: float, y: float, half: int = 4) -> tuple[np.ndarray, float]:
    """Intensity-weighted centroid (px) and diameter (px, from the area darker than half the peak) of
    the dark dot nearest (x, y)."""
    xi, yi = round(x), round(y)
    win = gray[yi - half : yi + half + 1, xi - half : xi + half + 1].astype(float)
    border = np.r_[win[0], win[-1], win[:, 0], win[:, -1]]
    dark = np.clip(np.median(border) - win, 0, None)
    diameter = 2 * np.sqrt((dark > 0.5 * dark.max()).sum() / np.pi)
    dark[dark < 0.1 * dark.max()] = 0
    gy, gx = np.mgrid[-half : half + 1, -half : half + 1]
    c = np.array([(dark * gx).sum() / dark.sum() + xi, (dark * gy).sum() / dark.sum() + yi])
    return c, diameter


@pytest.fixture(scope="module")
def rendered(tmp_path_factory) -> dict[str, Path]:
    """Every scenario, rendered once as a small clip."""
    root = tmp_path_factory.mktemp("synth")
    return {name: render(scenario_config(name, **SMALL), root / name).clip.parent for name in SCENARIOS}


@pytest.mark.parametrize("name", list(SCENARIOS))
def test_scenario_renders_with_exact_times(rendered: dict[str, Path], name: str):
    out = rendered[name]
    truth = load_truth(out / "truth.csv")
    times, grays = decode(out / "clip.mp4")
    assert len(times) == len(truth["t_s"]) >= 50
    assert grays[0].shape == (360, 640)
    np.testing.assert_allclose(times, truth["t_s"], rtol=0, atol=1e-6)
    assert truth["t_s"][0] == 0.0
    dt = np.diff(truth["t_s"])
    if name == "vfr":
        assert dt.std() > 0.03 / 30 and dt.max() > 1.7 / 30  # jitter and at least one dropped frame
    else:
        np.testing.assert_allclose(dt, 1 / 30, atol=1e-12)

    spec = json.loads((out / "spec.json").read_text())
    assert spec["version"] == 1 and spec["frame"] == 0
    assert [p["id"] for p in spec["bridge_points"]] == list(BRIDGE_IDS)
    assert [p["label"] for p in spec["bridge_points"]] == [f"{i}/8 L" for i in range(1, 8)]
    assert [p["id"] for p in spec["reference_points"]] == list(REFERENCE_IDS)
    np.testing.assert_array_equal(
        [p["world_mm"] for p in spec["reference_points"]], reference_world_mm(3000.0)
    )
    for p in spec["bridge_points"] + spec["reference_points"]:
        assert abs(p["pixel"][0] - truth[f"{p['id']}_x_px"][0]) <= 0.05 + 1e-9
        assert abs(p["pixel"][1] - truth[f"{p['id']}_y_px"][0]) <= 0.05 + 1e-9
        assert 0 < p["pixel"][0] < 639 and 0 < p["pixel"][1] < 359
    assert (spec["camera"] is not None) == (name == "lens")
    assert (
        spec["tracking"] == {"method": "pfp"} and spec["vehicle"] == {"mode": "off"} and spec["tfa"] is None
    )
    model = spec["vbi_model"]
    assert model["span_mm"] == 3000.0 and model["bridge_freqs_hz"][:2] == [4.7, 19.1]
    assert model["mass_ratio"] == pytest.approx(0.27) and model["speed_mm_s"] == 1000.0


def test_truth_columns_and_values():
    truth = Scene(scenario_config("handheld", **SMALL), textures=False).truth
    expected = ["t_s"]
    expected += [f"{p}_{a}_mm" for p in BRIDGE_IDS for a in ("dx", "dy")]
    expected += [f"{p}_{a}_px" for p in BRIDGE_IDS + REFERENCE_IDS for a in ("x", "y")]
    expected += ["x_mm", "speed_mm_s"]
    expected += [f"{w}_{a}_mm" for w in WHEEL_IDS for a in ("x", "y")]
    expected += [f"{w}_box_{a}_px" for w in WHEEL_IDS for a in ("x", "y", "w", "h")]
    assert list(truth) == expected
    for p in BRIDGE_IDS:
        assert np.all(truth[f"{p}_dx_mm"] == 0) and truth[f"{p}_dy_mm"][0] == 0
    dy = truth["p4_dy_mm"]
    assert dy.max() > 4.0  # the vehicle at midspan deflects it by ~6 mm, downward positive
    np.testing.assert_allclose(truth["x_mm"], 1000.0 * (truth["t_s"] - 1.0))
    np.testing.assert_allclose(truth["front_x_mm"] - truth["rear_x_mm"], 400.0)
    assert np.all(truth["rear_box_w_px"] > 5) and np.all(truth["rear_box_h_px"] > 5)


def test_csv_round_trip_is_exact(rendered: dict[str, Path]):
    truth = load_truth(rendered["handheld"] / "truth.csv")
    expected = Scene(scenario_config("handheld", **SMALL), textures=False).truth
    assert list(truth) == list(expected)
    for name, values in expected.items():
        np.testing.assert_array_equal(truth[name], values, err_msg=name)


def test_deterministic_for_a_seed(tmp_path: Path):
    cfg = scenario_config("handheld", width=320, height=180, fps=30.0, duration_s=0.5, seed=7)
    a, b = render(cfg, tmp_path / "a"), render(cfg, tmp_path / "b")
    assert a.truth.read_bytes() == b.truth.read_bytes()
    assert a.spec.read_bytes() == b.spec.read_bytes()
    for ga, gb in zip(decode(a.clip)[1], decode(b.clip)[1], strict=True):
        np.testing.assert_array_equal(ga, gb)
    other = Scene(scenario_config("handheld", width=320, height=180, fps=30.0, duration_s=0.5, seed=8), False)
    assert np.abs(other.truth["s1_x_px"] - load_truth(a.truth)["s1_x_px"]).max() > 0.05


@pytest.mark.parametrize("name", ["static", "lens"])
def test_dots_are_small_and_centred_on_the_truth(rendered: dict[str, Path], name: str):
    out = rendered[name]
    truth = load_truth(out / "truth.csv")
    _, grays = decode(out / "clip.mp4")
    errors, diameters = [], []
    for k in range(0, len(grays), 6):
        for p in BRIDGE_IDS + REFERENCE_IDS:
            xy = np.array([truth[f"{p}_x_px"][k], truth[f"{p}_y_px"][k]])
            c, d = dot_measure(grays[k], *xy)
            errors.append(c - xy)
            diameters.append(d)
    errors = np.asarray(errors)
    assert 2.0 <= min(diameters) and max(diameters) <= 4.0
    assert np.sqrt((errors**2).mean()) < 0.06
    assert np.abs(errors).max() < 0.15


def test_camera_motion_of_the_scenarios_at_1080p60():
    stats = {}
    for name in ("static", "handheld", "handheld_hard"):
        truth = Scene(scenario_config(name, duration_s=3.0), textures=False).truth
        stats[name] = frame_motion_px(truth)
    assert stats["static"].max() == 0.0
    hand = stats["handheld"]
    assert 0.5 < np.median(hand) < 2.0 and 2.0 < hand.max() < 5.0
    hard = stats["handheld_hard"]
    assert 0.5 < np.median(hard) < 2.0 and 7.0 <= hard.max() < 14.0


def test_lens_spec_camera_reproduces_the_truth(rendered: dict[str, Path]):
    out = rendered["lens"]
    spec = json.loads((out / "spec.json").read_text())
    truth = load_truth(out / "truth.csv")
    cam = spec["camera"]
    assert cam["model"] == "pinhole" and cam["dist"][0] <= -0.1
    K = np.array([[cam["fx"], cam["skew"], cam["cx"]], [0, cam["fy"], cam["cy"]], [0, 0, 1.0]])
    dist = np.array(cam["dist"])
    world_ref = np.array([p["world_mm"] for p in spec["reference_points"]], dtype=np.float64)
    ids = BRIDGE_IDS + REFERENCE_IDS
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12)

    def world_of_bridge(k: int, undistort: bool) -> np.ndarray:
        px = np.array([[truth[f"{p}_x_px"][k], truth[f"{p}_y_px"][k]] for p in ids])
        if undistort:
            px = cv2.undistortPoints(px.reshape(-1, 1, 2), K, dist, None, None, K, crit).reshape(-1, 2)
        H, _ = cv2.findHomography(px[7:], world_ref, 0)
        return cv2.perspectiveTransform(px[:7].reshape(-1, 1, 2), H).reshape(-1, 2)

    x_true = np.arange(1, 8) * 3000.0 / 8
    w0 = world_of_bridge(0, True)
    np.testing.assert_allclose(w0[:, 0], x_true, atol=1e-3)
    assert np.all(
        np.abs(w0[:, 1] - Scene(scenario_config("lens", **SMALL), textures=False).marker_y_mm) < 1.0
    )  # at rest but for the ambient vibration
    for k in range(0, len(truth["t_s"]), 5):
        wk = world_of_bridge(k, True)
        np.testing.assert_allclose(wk[:, 0], x_true, atol=1e-3)
        dy = np.array([truth[f"{p}_dy_mm"][k] for p in BRIDGE_IDS])
        np.testing.assert_allclose(wk[:, 1] - w0[:, 1], dy, atol=1e-3)
    raw = world_of_bridge(0, False)  # without the lens model, the error is large
    assert np.abs(raw[:, 1] - w0[:, 1]).max() > 5.0


def test_bad_configuration_raises_input_error():
    with pytest.raises(InputError, match="unknown scenario"):
        scenario_config("windy")
    with pytest.raises(InputError, match="unknown synth option"):
        scenario_config("static", colour="red")
    with pytest.raises(InputError, match="even"):
        scenario_config("static", width=641)
    with pytest.raises(InputError, match="duration_s"):
        scenario_config("static", duration_s=0.01)
    with pytest.raises(InputError, match="motion"):
        scenario_config("handheld", motion={"shake": 3})
    cfg = scenario_config("handheld", bridge={"ambient_rms_mm": 0.0}, motion={"jerks": 2})
    assert cfg.bridge.ambient_rms_mm == 0.0 and cfg.motion.jerks == 2 and cfg.motion.tremor_rot_mrad > 0
