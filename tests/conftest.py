"""Shared fixtures: small synthetic clips rendered once per test session."""

from __future__ import annotations

from pathlib import Path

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
