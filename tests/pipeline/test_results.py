"""Result files exactly as CONTRACT §3: columns, empty cells for invalid samples, round trip."""

import json

import numpy as np

from pipeline.results import Displacement, PointTrack, Result, read_csv, write_result


def _result():
    t = np.array([0.0, 1 / 60, 2 / 60])
    valid = np.array([True, False, True])
    pts = [
        PointTrack("p1", "bridge", "1/8 L", np.array([10.0, 11, 12]), np.array([5.0, 5, 6]), valid, resets=1),
        PointTrack("s1", "reference", "", np.array([1.0, 1, 1]), np.array([2.0, 2, 2]), np.ones(3, bool)),
    ]
    disp = {"p1": Displacement(np.array([0.0, 0.1, 0.2]), np.array([0.0, 1.5, -2.25]), valid)}
    return Result(
        video={
            "width": 640,
            "height": 360,
            "fps": 60.0,
            "frames": 3,
            "duration_s": 0.05,
            "codec": "h264",
            "rotation": 0,
        },
        t_s=t,
        points=pts,
        displacement=disp,
        scale_mm_per_px=2.0,
        timings_s={"decode": 0.1, "track": 0.2, "detect": 0.0, "tfa": 0.0, "total": 0.3},
    )


def test_files_and_columns(tmp_path):
    paths = write_result(_result(), tmp_path)
    assert [p.name for p in paths] == ["result.json", "displacement.csv", "tracks_px.csv"]
    lines = (tmp_path / "displacement.csv").read_text().splitlines()
    assert lines[0] == "t_s,p1_dx_mm,p1_dy_mm,p1_valid"
    assert lines[2] == "0.016667,,,0"  # an invalid sample is empty, not a repeated value
    assert lines[3] == "0.033333,0.2000,-2.2500,1"
    tracks = (tmp_path / "tracks_px.csv").read_text().splitlines()
    assert tracks[0] == "t_s,p1_x_px,p1_y_px,p1_valid,s1_x_px,s1_y_px,s1_valid"
    assert tracks[2].startswith("0.016667,,,0,1.0000")


def test_summary_json(tmp_path):
    write_result(_result(), tmp_path)
    doc = json.loads((tmp_path / "result.json").read_text())
    assert set(doc) == {"version", "video", "points", "scale_mm_per_px", "vehicle", "tfa", "timings_s"}
    assert doc["points"][0] == {
        "id": "p1",
        "kind": "bridge",
        "label": "1/8 L",
        "valid_fraction": round(2 / 3, 6),
        "resets": 1,
    }
    assert doc["vehicle"] is None and doc["tfa"] is None
    assert set(doc["timings_s"]) == {"decode", "track", "detect", "tfa", "total"}


def test_read_csv_round_trip(tmp_path):
    write_result(_result(), tmp_path)
    d = read_csv(tmp_path / "displacement.csv")
    assert np.isnan(d["p1_dy_mm"][1]) and d["p1_dy_mm"][2] == -2.25
