"""``pipeline.analysis.analyze``: reference frame, progress, cancellation, reference-point models."""

from __future__ import annotations

import json

import numpy as np
import pytest

from pipeline.accuracy import displacement_accuracy, overall
from pipeline.analysis import analyze
from pipeline.errors import Cancelled, SpecError
from pipeline.synth import load_truth


def _load(d):
    return json.loads((d / "spec.json").read_text()), load_truth(d / "truth.csv")


def test_displacement_is_relative_to_the_spec_frame(static_clip):
    spec, truth = _load(static_clip)
    k0 = 7
    spec["frame"] = k0
    for p in spec["bridge_points"] + spec["reference_points"]:
        p["pixel"] = [round(truth[f"{p['id']}_x_px"][k0], 1), round(truth[f"{p['id']}_y_px"][k0], 1)]
    res = analyze(static_clip / "clip.mp4", spec)
    d = res.displacement["p4"]
    assert not d.valid[:k0].any() and d.valid[k0:].mean() > 0.98
    assert d.dy_mm[k0] == 0.0
    err = d.dy_mm[k0:] - (truth["p4_dy_mm"][k0:] - truth["p4_dy_mm"][k0])
    assert np.sqrt(np.mean(err**2)) / res.scale_mm_per_px < 0.15
    assert np.isnan(res.points[0].x_px[:k0]).all()


def test_progress_is_reported_and_cancel_stops_the_work(static_clip):
    spec, _ = _load(static_clip)
    seen = []
    analyze(static_clip / "clip.mp4", spec, on_progress=lambda stage, f: seen.append((stage, f)))
    fractions = [f for _, f in seen]
    assert fractions == sorted(fractions) and fractions[-1] == 1.0 and len(seen) >= 10
    polls = []

    def cancel_after_three() -> bool:
        polls.append(1)
        return len(polls) >= 3

    with pytest.raises(Cancelled):
        analyze(static_clip / "clip.mp4", spec, should_cancel=cancel_after_three)


@pytest.mark.parametrize("n_ref", [2, 3, 4])
def test_two_three_and_four_reference_points(static_clip, n_ref):
    """2 points give a similarity, 3 an affine map, 4 a homography. On a tripod clip the map is the same
    in every frame, so even the similarity's model error cancels in the displacement."""
    spec, truth = _load(static_clip)
    spec["reference_points"] = [spec["reference_points"][i] for i in (0, 2, 1, 3)[:n_ref]]
    res = analyze(static_clip / "clip.mp4", spec)
    o = overall(displacement_accuracy(res, truth))
    assert o["min_valid_fraction"] > 0.98
    assert o["rmse_px"] < 0.1, o


def test_a_bad_vehicle_part_is_rejected_before_work(static_clip, tmp_path):
    """vehicle.mode is no longer rejected; a model that does not exist is, before any frame is decoded."""
    spec, _ = _load(static_clip)
    spec["vehicle"] = {"mode": "detect", "model": str(tmp_path / "none.onnx")}
    polls = []
    with pytest.raises(SpecError, match=r"vehicle\.model"):
        analyze(static_clip / "clip.mp4", spec, should_cancel=lambda: bool(polls.append(1)))
    assert polls == []
