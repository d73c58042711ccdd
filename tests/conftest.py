"""Shared fixtures: small synthetic phantoms and the bundled CT head."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from hypothesis import settings


os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")

REPO = Path(__file__).resolve().parents[1]
SAMPLE_CT = REPO / "sample_data" / "ct_head.vti"

settings.register_profile("ci", max_examples=25, deadline=None)
settings.load_profile("ci")


@pytest.fixture(scope="session")
def ct_volume():
    from volrend.registry import load_volume

    vol, _ = load_volume(SAMPLE_CT)
    return vol
