"""Shared fixtures: small synthetic clips rendered once per test session."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from pipeline import synth

SMALL = {"width": 640, "height": 360, "fps": 30.0, "duration_s": 2.0, "seed": 1}


@pytest.fixture(scope="session")
def clip_factory(tmp_path_factory):
    """``clip_factory(scenario, **overrides) -> Path`` of a rendered clip directory (cached)."""
    cache: dict[tuple, Path] = {}

    def make(scenario: str, **overrides) -> Path:
        cfg = {**SMALL, **overrides}
        key = (scenario, tuple(sorted(cfg.items())))
        if key not in cache:
            d = tmp_path_factory.mktemp(f"clip_{scenario}")
            synth.render(synth.scenario_config(scenario, **cfg), d)
            cache[key] = d
        return cache[key]

    return make


@pytest.fixture(scope="session")
def static_clip(clip_factory) -> Path:
    return clip_factory("static")


SHARED_DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
BUS_JPG = SHARED_DATA / "bus.jpg"
BUS_PEOPLE = [(671, 380, 139, 498), (51, 396, 197, 507), (222, 406, 123, 452)]
"""The people of bus.jpg (x, y, w, h photo px; ../shared/data/README.md's YOLOv8n measurement)."""


class BusClip:
    """``bus.jpg`` moving 1 px a frame to the right across a grey canvas: ``path``, ``fps``, ``frames``;
    :meth:`people` gives the people's boxes in frame ``k`` (frame px)."""

    fps, frames, width, height, x0, y0 = 20, 30, 930, 1140, 40, 30

    def __init__(self, path: Path):
        self.path = path

    def people(self, k: int) -> list[tuple[int, int, int, int]]:
        return [(x + self.x0 + k, y + self.y0, w, h) for x, y, w, h in BUS_PEOPLE]


@pytest.fixture(scope="session")
def bus_clip(tmp_path_factory) -> BusClip:
    """The bus clip (H.264, crf 18); skipped when ../shared/data is absent."""
    from fractions import Fraction

    import av
    import cv2
    import numpy as np

    if not BUS_JPG.is_file():
        pytest.skip(f"real test data absent: {BUS_JPG} (see ../shared/data/README.md)")
    bus = cv2.imread(str(BUS_JPG))
    clip = BusClip(tmp_path_factory.mktemp("bus") / "bus.mp4")
    with av.open(str(clip.path), "w") as c:
        s = c.add_stream("libx264", rate=Fraction(clip.fps))
        s.width, s.height, s.pix_fmt = clip.width, clip.height, "yuv420p"
        s.options = {"crf": "18"}
        for k in range(clip.frames):
            img = np.full((clip.height, clip.width, 3), 128, np.uint8)
            img[clip.y0 : clip.y0 + bus.shape[0], clip.x0 + k : clip.x0 + k + bus.shape[1]] = bus
            for p in s.encode(av.VideoFrame.from_ndarray(img, format="bgr24")):
                c.mux(p)
        for p in s.encode(None):
            c.mux(p)
    return clip


def people_blurred(src, dst, people) -> list[tuple[int, int, float]]:
    """For each person box: (x, y, ratio) of the Laplacian variance of ``dst`` over ``src`` on the
    person's head and torso (the middle half of the box's width, its 1/8..1/2 height band)."""
    import cv2

    def lap(img):
        return cv2.Laplacian(cv2.cvtColor(img, cv2.COLOR_BGR2GRAY), cv2.CV_64F)

    ls, ld = lap(src), lap(dst)
    out = []
    for x, y, w, h in people:
        sl = np.s_[y + h // 8 : y + h // 2, x + w // 4 : x + 3 * w // 4]
        out.append((x, y, float(ld[sl].var() / ls[sl].var())))
    return out
