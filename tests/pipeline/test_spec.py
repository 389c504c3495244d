"""pipeline.spec: the job spec of CONTRACT §2, its defaults and its error messages."""

from __future__ import annotations

import copy
import json
from pathlib import Path
from typing import Any

import pytest

from pipeline.errors import InputError, SpecError
from pipeline.spec import (
    FisheyeCamera,
    PinholeCamera,
    Spec,
    TfaParams,
    VehicleDetect,
    VehicleOff,
    VehicleTrack,
    check_against_video,
    load_spec,
    parse_spec,
)
from pipeline.video import VideoInfo

# CONTRACT §2's example, with a bridge point p4 for its tfa.signal to name
EXAMPLE_JSON = """
{
  "version": 1,
  "frame": 0,
  "bridge_points":    [{"id": "p1", "pixel": [812.4, 530.0], "label": "1/8 L"},
                       {"id": "p4", "pixel": [1500.0, 520.0], "label": "1/2 L"}],
  "reference_points": [{"id": "s1", "pixel": [640.0, 536.0], "world_mm": [0, 0]},
                       {"id": "s2", "pixel": [3200.0, 540.0], "world_mm": [3000, 0]}],
  "camera":   null,
  "tracking": {"method": "pfp", "window_px": 5, "min_error_score": 0.98, "max_fb_error_px": 1.0},
  "vehicle":  {"mode": "off"},
  "tfa":      {"signal": "p4", "axis": "y", "method": "rmst", "f_min_hz": 0.5, "f_max_hz": 30,
               "params": "auto"},
  "vbi_model": null
}
"""

MINIMAL: dict[str, Any] = {
    "bridge_points": [{"id": "p1", "pixel": [100, 200]}],
    "reference_points": [
        {"id": "s1", "pixel": [10, 210], "world_mm": [0, 0]},
        {"id": "s2", "pixel": [1900, 215], "world_mm": [3000, 0]},
    ],
}

FULL: dict[str, Any] = {
    "version": 1,
    "frame": 3,
    "bridge_points": [
        {"id": "p1", "pixel": [500.5, 400.25], "label": "1/4 L"},
        {"id": "p2", "pixel": [960, 410], "label": "1/2 L"},
    ],
    "reference_points": [
        {"id": "s1", "pixel": [40, 420], "world_mm": [0, 0]},
        {"id": "s2", "pixel": [1880, 430], "world_mm": [3000, 0]},
        {"id": "s3", "pixel": [40, 120], "world_mm": [0, -500]},
        {"id": "s4", "pixel": [1880, 130], "world_mm": [3000, -500]},
    ],
    "camera": {
        "model": "pinhole",
        "fx": 1500,
        "fy": 1500.5,
        "cx": 960,
        "cy": 540,
        "skew": 0,
        "dist": [0.1, -0.05, 0.001, 0.0, 0.01],
    },
    "tracking": {
        "method": "klt",
        "window_px": 7,
        "min_error_score": 0.95,
        "max_fb_error_px": 0.5,
        "predict": "velocity",
        "refine": "none",
    },
    "vehicle": {
        "mode": "track",
        "frame": 2,
        "wheels": [
            {"id": "rear", "box_px": [100, 600, 80, 80]},
            {"id": "front", "box_px": [400, 600, 80, 80]},
        ],
    },
    "tfa": {
        "signal": "p2",
        "axis": "x",
        "method": "mst",
        "f_min_hz": 1,
        "f_max_hz": 12,
        "params": {"alpha": 1.5, "beta": 0.2, "gamma": 0},
    },
    "vbi_model": {
        "span_mm": 3000,
        "span_start_mm": 0,
        "bridge_freqs_hz": [4.7, 19.1],
        "vehicle_freq_hz": 3.0,
        "mass_ratio": 0.27,
        "speed_mm_s": 1000,
        "entry_s": 0.5,
    },
}

INFO = VideoInfo(width=1920, height=1080, fps=60.0, frames=100, duration_s=100 / 60, codec="h264", rotation=0)


def with_(base: dict[str, Any], **changes: Any) -> dict[str, Any]:
    d = copy.deepcopy(base)
    d.update(changes)
    return d


def errors_of(data: Any) -> list[tuple[str, str]]:
    with pytest.raises(SpecError) as err:
        parse_spec(data)
    assert isinstance(err.value, InputError)
    assert "\n" not in str(err.value)
    return err.value.errors


def fields_of(data: Any) -> list[str]:
    return [f for f, _ in errors_of(data)]


# ----------------------------------------------------------------------------------------------
# Valid specs and defaults


def test_defaults_filled() -> None:
    spec = parse_spec(MINIMAL)
    d = spec.to_dict()
    assert d["version"] == 1 and d["frame"] == 0
    assert d["bridge_points"] == [{"id": "p1", "pixel": [100.0, 200.0], "label": ""}]
    assert d["camera"] is None and d["tfa"] is None and d["vbi_model"] is None
    assert d["tracking"] == {
        "method": "pfp",
        "window_px": 5,
        "min_error_score": 0.98,
        "max_fb_error_px": 1.0,
        "predict": "background",
        "refine": "anchor",
    }
    assert d["vehicle"] == {"mode": "off"}
    assert isinstance(spec.vehicle, VehicleOff)
    json.dumps(d, allow_nan=False)  # JSON-ready


def test_nested_defaults_filled() -> None:
    spec = parse_spec(
        with_(
            MINIMAL,
            camera={"model": "pinhole", "fx": 1000, "fy": 1000, "cx": 960, "cy": 540},
            vehicle={"mode": "detect"},
            tfa={"signal": "p1"},
            vbi_model={"span_mm": 3000, "bridge_freqs_hz": [4.7], "vehicle_freq_hz": 3, "mass_ratio": 0.2},
        )
    )
    assert isinstance(spec.camera, PinholeCamera)
    assert spec.camera.skew == 0 and spec.camera.dist == [0.0] * 5
    assert isinstance(spec.vehicle, VehicleDetect)
    assert (
        spec.vehicle.model,
        spec.vehicle.classes,
        spec.vehicle.min_confidence,
        spec.vehicle.every_k_frames,
    ) == ("default", ["wheel"], 0.4, 1)
    assert spec.tfa is not None
    assert (spec.tfa.axis, spec.tfa.method, spec.tfa.f_min_hz, spec.tfa.f_max_hz, spec.tfa.params) == (
        "y",
        "rmst",
        0.5,
        30.0,
        "auto",
    )
    assert spec.vbi_model is not None
    assert (spec.vbi_model.span_start_mm, spec.vbi_model.speed_mm_s, spec.vbi_model.entry_s) == (0, None, 0)
    fisheye = parse_spec(
        with_(MINIMAL, camera={"model": "fisheye", "fx": 800, "fy": 800, "cx": 960, "cy": 540})
    )
    assert isinstance(fisheye.camera, FisheyeCamera) and fisheye.camera.dist == (0, 0, 0, 0)


def test_contract_example_round_trips() -> None:
    spec = parse_spec(json.loads(EXAMPLE_JSON))
    assert spec.tfa is not None and spec.tfa.signal == "p4"
    again = parse_spec(json.loads(json.dumps(spec.to_dict())))
    assert again == spec
    assert again.to_dict() == spec.to_dict()


def test_full_spec_round_trips() -> None:
    spec = parse_spec(FULL)
    assert isinstance(spec.vehicle, VehicleTrack) and [w.id for w in spec.vehicle.wheels] == ["rear", "front"]
    assert spec.tfa is not None and isinstance(spec.tfa.params, TfaParams)
    assert spec.reference_points[2].world_mm == (0.0, -500.0)
    assert parse_spec(json.loads(json.dumps(spec.to_dict()))) == spec


@pytest.mark.parametrize("n", [4, 5, 8, 12, 14])
def test_pinhole_dist_lengths(n: int) -> None:
    cam = {"model": "pinhole", "fx": 1, "fy": 1, "cx": 0, "cy": 0, "dist": [0.0] * n}
    assert len(parse_spec(with_(MINIMAL, camera=cam)).camera.dist) == n  # type: ignore[union-attr]


def test_spec_is_frozen() -> None:
    spec = parse_spec(MINIMAL)
    with pytest.raises(Exception):  # noqa: B017 - pydantic's ValidationError for a frozen instance
        spec.frame = 2  # type: ignore[misc]


# ----------------------------------------------------------------------------------------------
# Bad inputs name their field


def test_unknown_fields_top_level_and_nested() -> None:
    assert errors_of(with_(MINIMAL, surprise=1)) == [("surprise", "unknown field")]
    bad = with_(MINIMAL, tracking={"windw_px": 5})
    bad["bridge_points"][0]["colour"] = "red"
    assert errors_of(bad) == [
        ("bridge_points[0].colour", "unknown field"),
        ("tracking.windw_px", "unknown field"),
    ]
    assert errors_of(
        with_(MINIMAL, camera={"model": "fisheye", "fx": 1, "fy": 1, "cx": 0, "cy": 0, "skew": 0})
    ) == [("camera.skew", "unknown field")]
    assert errors_of(with_(MINIMAL, vehicle={"mode": "off", "wheels": []})) == [
        ("vehicle.wheels", "unknown field")
    ]


def test_required_fields() -> None:
    assert errors_of({}) == [("bridge_points", "required"), ("reference_points", "required")]
    bad = copy.deepcopy(MINIMAL)
    del bad["reference_points"][1]["world_mm"]
    assert errors_of(bad) == [("reference_points[1].world_mm", "required")]


def test_nan_from_json_text() -> None:
    text = json.dumps(MINIMAL).replace("[100, 200]", "[NaN, 200]")
    data = json.loads(text)  # Python's json accepts NaN
    [(field, msg)] = errors_of(data)
    assert field == "bridge_points[0].pixel[0]"
    assert msg.startswith("must be a finite number")
    assert fields_of(with_(MINIMAL, tracking={"max_fb_error_px": float("inf")})) == [
        "tracking.max_fb_error_px"
    ]


def test_one_reference_point() -> None:
    bad = with_(MINIMAL, reference_points=MINIMAL["reference_points"][:1])
    assert errors_of(bad) == [("reference_points", "at least 2 are needed (got 1)")]
    assert errors_of(with_(MINIMAL, bridge_points=[])) == [("bridge_points", "at least 1 is needed (got 0)")]


def test_duplicate_ids() -> None:
    bad = copy.deepcopy(MINIMAL)
    bad["reference_points"][1]["id"] = "p1"
    assert errors_of(bad) == [("reference_points[1].id", "duplicate id 'p1'")]
    bad = with_(FULL)
    bad["vehicle"]["wheels"][1]["id"] = "rear"
    assert errors_of(bad) == [("vehicle.wheels[1].id", "duplicate id 'rear'")]


def test_bad_ids() -> None:
    bad = copy.deepcopy(MINIMAL)
    bad["bridge_points"][0]["id"] = "my point"
    assert fields_of(bad) == ["bridge_points[0].id"]
    bad["bridge_points"][0]["id"] = ""
    assert fields_of(bad) == ["bridge_points[0].id"]


@pytest.mark.parametrize(
    ("tracking", "field", "message"),
    [
        ({"window_px": 4}, "tracking.window_px", "must be odd"),
        ({"window_px": 1}, "tracking.window_px", "must be ≥ 3"),
        ({"window_px": 33}, "tracking.window_px", "must be ≤ 31"),
        ({"window_px": 5.0}, "tracking.window_px", "must be an integer"),
        ({"window_px": "5"}, "tracking.window_px", "must be an integer"),
        ({"method": "lk"}, "tracking.method", "must be 'pfp' or 'klt'"),
        ({"min_error_score": 1.5}, "tracking.min_error_score", "must be ≤ 1"),
        ({"max_fb_error_px": 0}, "tracking.max_fb_error_px", "must be > 0"),
        ({"predict": "none"}, "tracking.predict", "must be 'background' or 'velocity'"),
        ({"refine": True}, "tracking.refine", "must be 'anchor' or 'none'"),
    ],
)
def test_bad_tracking(tracking: dict[str, Any], field: str, message: str) -> None:
    [(f, m)] = errors_of(with_(MINIMAL, tracking=tracking))
    assert f == field
    assert m.startswith(message)


def test_types_are_strict() -> None:
    assert fields_of(with_(MINIMAL, frame=True)) == ["frame"]
    assert fields_of(with_(MINIMAL, frame=-1)) == ["frame"]
    assert fields_of(with_(MINIMAL, version=2)) == ["version"]
    assert fields_of(with_(MINIMAL, version=True)) == ["version"]
    bad = copy.deepcopy(MINIMAL)
    bad["bridge_points"][0]["pixel"] = ["100", 200]
    assert errors_of(bad) == [("bridge_points[0].pixel[0]", "must be a number (got '100')")]
    bad["bridge_points"][0]["pixel"] = [1, 2, 3]
    assert errors_of(bad) == [("bridge_points[0].pixel", "must be [x, y] (got 3 values)")]
    assert errors_of([1, 2]) == [("", "the spec must be a JSON object (got a list)")]


@pytest.mark.parametrize(
    ("camera", "field"),
    [
        (
            {"model": "pinhole", "fx": 1000, "fy": 1000, "cx": 960, "cy": 540, "dist": [0, 0, 0]},
            "camera.dist",
        ),
        ({"model": "pinhole", "fx": 1000, "fy": 1000, "cx": 960, "cy": 540, "dist": [0] * 6}, "camera.dist"),
        ({"model": "fisheye", "fx": 1000, "fy": 1000, "cx": 960, "cy": 540, "dist": [0] * 5}, "camera.dist"),
        ({"model": "pinhole", "fx": 0, "fy": 1000, "cx": 960, "cy": 540}, "camera.fx"),
        ({"model": "pinhole", "fy": 1000, "cx": 960, "cy": 540}, "camera.fx"),
        ({"model": "kannala", "fx": 1}, "camera.model"),
        ({"fx": 1}, "camera.model"),
        ("pinhole", "camera"),
    ],
)
def test_bad_camera(camera: Any, field: str) -> None:
    assert fields_of(with_(MINIMAL, camera=camera)) == [field]


def test_bad_camera_dist_messages() -> None:
    cam = {"model": "pinhole", "fx": 1, "fy": 1, "cx": 0, "cy": 0, "dist": [0, 0, 0]}
    assert errors_of(with_(MINIMAL, camera=cam)) == [
        ("camera.dist", "must have 4, 5, 8, 12 or 14 coefficients (got 3)")
    ]
    assert errors_of(with_(MINIMAL, camera={"model": "x"})) == [
        ("camera.model", "must be 'pinhole' or 'fisheye' (got 'x')")
    ]


def test_bad_vehicle() -> None:
    assert fields_of(with_(MINIMAL, vehicle={"mode": "drive"})) == ["vehicle.mode"]
    assert fields_of(with_(MINIMAL, vehicle={})) == ["vehicle.mode"]
    assert fields_of(with_(MINIMAL, vehicle={"mode": "track"})) == ["vehicle.wheels"]
    assert fields_of(with_(MINIMAL, vehicle={"mode": "track", "wheels": []})) == ["vehicle.wheels"]
    assert fields_of(
        with_(MINIMAL, vehicle={"mode": "track", "wheels": [{"id": "a", "box_px": [0, 0, 0, 4]}]})
    ) == ["vehicle.wheels[0].box_px"]
    assert fields_of(
        with_(MINIMAL, vehicle={"mode": "track", "wheels": [{"id": "a", "box_px": [0, 0, 4]}]})
    ) == ["vehicle.wheels[0].box_px"]
    assert fields_of(
        with_(MINIMAL, vehicle={"mode": "detect", "min_confidence": 0, "every_k_frames": 0})
    ) == ["vehicle.min_confidence", "vehicle.every_k_frames"]
    assert fields_of(with_(MINIMAL, vehicle={"mode": "detect", "min_confidence": 1.01})) == [
        "vehicle.min_confidence"
    ]


def test_bad_tfa() -> None:
    base = with_(MINIMAL, tfa={"signal": "p1"})
    assert errors_of(with_(base, tfa={"signal": "p9"})) == [
        ("tfa.signal", "'p9' names no bridge point (have 'p1')")
    ]
    [(f, m)] = errors_of(with_(base, tfa={"signal": "s1"}))
    assert f == "tfa.signal" and "reference point" in m
    assert fields_of(with_(base, tfa={"signal": "p1", "f_min_hz": 5, "f_max_hz": 5})) == ["tfa.f_max_hz"]
    assert fields_of(with_(base, tfa={"signal": "p1", "f_min_hz": 0})) == ["tfa.f_min_hz"]
    assert fields_of(with_(base, tfa={"signal": "p1", "axis": "z", "method": "wavelet"})) == [
        "tfa.axis",
        "tfa.method",
    ]
    assert fields_of(with_(base, tfa={"signal": "p1", "params": "manual"})) == ["tfa.params"]
    assert fields_of(with_(base, tfa={"signal": "p1", "params": 3})) == ["tfa.params"]
    assert errors_of(with_(base, tfa={"signal": "p1", "params": {"alpha": 0, "beta": 1}})) == [
        ("tfa.params.alpha", "must be > 0 (got 0)"),
        ("tfa.params.gamma", "required"),
    ]
    assert fields_of(
        with_(base, tfa={"signal": "p1", "params": {"alpha": 1, "beta": 1, "gamma": 1, "x": 1}})
    ) == ["tfa.params.x"]
    assert fields_of(with_(base, tfa={})) == ["tfa.signal"]


def test_bad_vbi_model() -> None:
    good = FULL["vbi_model"]
    assert fields_of(with_(MINIMAL, vbi_model=with_(good, span_mm=0))) == ["vbi_model.span_mm"]
    assert fields_of(with_(MINIMAL, vbi_model=with_(good, bridge_freqs_hz=[]))) == [
        "vbi_model.bridge_freqs_hz"
    ]
    assert fields_of(with_(MINIMAL, vbi_model=with_(good, bridge_freqs_hz=[4.7, -1]))) == [
        "vbi_model.bridge_freqs_hz[1]"
    ]
    assert fields_of(with_(MINIMAL, vbi_model=with_(good, vehicle_freq_hz=0, mass_ratio=-0.1))) == [
        "vbi_model.vehicle_freq_hz",
        "vbi_model.mass_ratio",
    ]
    assert parse_spec(with_(MINIMAL, vbi_model=with_(good, speed_mm_s=None))).vbi_model.speed_mm_s is None  # type: ignore[union-attr]


def _refs(*world: tuple[float, float]) -> list[dict[str, Any]]:
    return [
        {"id": f"s{i}", "pixel": [10 + 100 * i, 50 + 7 * i * i], "world_mm": list(w)}
        for i, w in enumerate(world)
    ]


def test_reference_geometry() -> None:
    assert fields_of(with_(MINIMAL, reference_points=_refs((0, 0), (0, 0)))) == [
        "reference_points[1].world_mm"
    ]
    # 3 on a line: no affine map
    [(f, m)] = errors_of(with_(MINIMAL, reference_points=_refs((0, 0), (1500, 0.5), (3000, 0))))
    assert f == "reference_points" and "on a line" in m
    parse_spec(with_(MINIMAL, reference_points=_refs((0, 0), (1500, 300), (3000, 0))))
    # 4 or more: 4 with no 3 on a line are needed
    assert fields_of(with_(MINIMAL, reference_points=_refs((0, 0), (1000, 0), (3000, 0), (0, -500)))) == [
        "reference_points"
    ]
    assert fields_of(
        with_(MINIMAL, reference_points=_refs((0, 0), (1000, 0), (2000, 0), (3000, 0), (0, 9)))
    ) == ["reference_points"]
    parse_spec(with_(MINIMAL, reference_points=_refs((0, 0), (1000, 0), (3000, 0), (0, -500), (3000, -500))))
    parse_spec(with_(MINIMAL, reference_points=_refs((0, 0), (3000, 0), (0, -500), (3000, -500))))


def test_all_field_errors_are_reported() -> None:
    bad = with_(MINIMAL, frame=-1, tracking={"window_px": 4}, surprise=0)
    bad["bridge_points"][0]["pixel"] = [float("nan"), 1]
    assert fields_of(bad) == ["frame", "bridge_points[0].pixel[0]", "tracking.window_px", "surprise"]
    err = SpecError(errors_of(bad))
    assert str(err).startswith("frame: must be ≥ 0")


# ----------------------------------------------------------------------------------------------
# Against the clip


def test_check_against_video_accepts_a_fitting_spec() -> None:
    spec = parse_spec(FULL)
    check_against_video(spec, INFO)


def test_pixels_outside_the_frame_all_reported() -> None:
    bad = copy.deepcopy(FULL)
    bad["bridge_points"].append({"id": "p3", "pixel": [1920, 500]})  # x must be ≤ 1919
    bad["reference_points"][0]["pixel"] = [-0.5, 10]
    bad["bridge_points"][0]["pixel"] = [100, 1079.5]
    spec = parse_spec(bad)
    with pytest.raises(SpecError) as err:
        check_against_video(spec, INFO)
    assert err.value.errors == [
        ("bridge_points[0].pixel", "outside the 1920×1080 frame"),
        ("bridge_points[2].pixel", "outside the 1920×1080 frame"),
        ("reference_points[0].pixel", "outside the 1920×1080 frame"),
    ]
    edge = with_(MINIMAL, bridge_points=[{"id": "p1", "pixel": [1919, 1079]}, {"id": "p2", "pixel": [0, 0]}])
    check_against_video(parse_spec(edge), INFO)


def test_frames_boxes_and_nyquist() -> None:
    bad = copy.deepcopy(FULL)
    bad["frame"] = 100
    bad["vehicle"]["frame"] = 250
    bad["vehicle"]["wheels"][1]["box_px"] = [1880, 600, 80, 80]
    bad["tfa"]["f_max_hz"] = 40
    with pytest.raises(SpecError) as err:
        check_against_video(parse_spec(bad), INFO)
    assert [f for f, _ in err.value.errors] == [
        "frame",
        "vehicle.frame",
        "vehicle.wheels[1].box_px",
        "tfa.f_max_hz",
    ]
    assert err.value.errors[3] == (
        "tfa.f_max_hz",
        "40 Hz is above the Nyquist frequency 30 Hz of this 60 fps clip",
    )
    assert err.value.errors[2] == ("vehicle.wheels[1].box_px", "outside the 1920×1080 frame")


def test_nyquist_of_a_ntsc_rate() -> None:
    info = VideoInfo(1920, 1080, 30000 / 1001, 100, 3.3, "h264", 0)
    bad = with_(MINIMAL, tfa={"signal": "p1", "f_max_hz": 15})
    with pytest.raises(
        SpecError,
        match=r"tfa.f_max_hz: 15 Hz is above the Nyquist frequency 14.985 Hz of this "
        r"29.97 fps clip",
    ):
        check_against_video(parse_spec(bad), info)


# ----------------------------------------------------------------------------------------------
# Files


def test_load_spec(tmp_path: Path) -> None:
    path = tmp_path / "spec.json"
    path.write_text(EXAMPLE_JSON, encoding="utf-8")
    assert load_spec(path) == parse_spec(json.loads(EXAMPLE_JSON))
    path.write_bytes(b"\xef\xbb\xbf" + EXAMPLE_JSON.encode())  # a BOM, as Windows editors write
    assert load_spec(str(path)).tfa is not None


def _file_error(path: Path) -> str:
    with pytest.raises(SpecError) as err:
        load_spec(path)
    msg = str(err.value)
    assert str(path) in msg and "\n" not in msg
    return msg


def test_load_spec_file_errors(tmp_path: Path) -> None:
    assert "no such file" in _file_error(tmp_path / "missing.json")
    assert "directory" in _file_error(tmp_path)
    p = tmp_path / "empty.json"
    p.write_text("")
    assert "empty" in _file_error(p)
    p = tmp_path / "bad.json"
    p.write_text('{\n  "frame": 0,\n  "bridge_points": [,]\n}\n')
    assert "invalid JSON at line 3, column 21" in _file_error(p)
    p = tmp_path / "latin1.json"
    p.write_bytes('{"label": "Brücke"}'.encode("latin-1"))
    assert "UTF-8" in _file_error(p)
    p = tmp_path / "dup.json"
    p.write_text('{"frame": 0, "frame": 1}')
    assert "'frame' appears twice" in _file_error(p)


def test_load_spec_validation_errors_keep_field_paths(tmp_path: Path) -> None:
    p = tmp_path / "spec.json"
    p.write_text(
        EXAMPLE_JSON.replace('"window_px": 5', '"window_px": 6').replace("[812.4, 530.0]", "[NaN, 530.0]")
    )
    with pytest.raises(SpecError) as err:
        load_spec(p)
    assert [f for f, _ in err.value.errors] == ["bridge_points[0].pixel[0]", "tracking.window_px"]


def test_json_schema_is_available() -> None:
    schema = Spec.model_json_schema()
    assert set(schema["required"]) == {"bridge_points", "reference_points"}
    assert schema["additionalProperties"] is False


def test_klt_defaults_to_the_conventional_window():
    from pipeline.spec import KLT_WINDOW_PX

    base = {
        "bridge_points": [{"id": "p1", "pixel": [10, 10]}],
        "reference_points": [
            {"id": "s1", "pixel": [0, 0], "world_mm": [0, 0]},
            {"id": "s2", "pixel": [20, 0], "world_mm": [100, 0]},
        ],
    }
    assert parse_spec(base).tracking.window_px == 5
    assert parse_spec({**base, "tracking": {"method": "klt"}}).tracking.window_px == KLT_WINDOW_PX == 21
    assert parse_spec({**base, "tracking": {"method": "klt", "window_px": 7}}).tracking.window_px == 7
