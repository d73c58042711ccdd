"""Stored-image regression tests: the bundled CT head at 96x96, against PNGs in ``tests/reference/``.

Each case renders one scene with the Python API and compares the 8-bit RGB image with
its stored reference under explicit tolerances: the mean absolute difference over all
channels at most ``MEAN_TOLERANCE`` (in 0-255 steps) and at most ``OFF_FRACTION`` of the
pixels off by more than ``PIXEL_TOLERANCE`` steps in any channel.  Float32 rounding on
another CPU or thread count moves a few edge pixels by a step or two; a wrong opacity,
colour, camera or compositing change moves many.

Regenerate the references (after a change that is meant to alter the pictures; look at
them before committing)::

    VOLREND_REGENERATE_REFERENCES=1 python -m pytest tests/test_reference_images.py -p no:cacheprovider
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

REFERENCE = Path(__file__).parent / "reference"
SIZE = (96, 96)
MEAN_TOLERANCE = 0.5
PIXEL_TOLERANCE = 8
OFF_FRACTION = 0.005
REGENERATE = bool(os.environ.get("VOLREND_REGENERATE_REFERENCES"))

CASES = {  # name → (preset, azimuth, elevation, blend)
    "ct_bone": ("ct-bone", 30.0, 10.0, None),
    "ct_skin_bone": ("ct-skin-bone", -60.0, 5.0, None),
    "ct_mip": ("ct-mip", 90.0, 0.0, "mip"),
}


def render_case(volume, name) -> np.ndarray:
    """The (96, 96, 3) uint8 image of case ``name``."""
    from volrend import Renderer, Sampling, Scene, get_preset, orbit_camera

    preset_name, azimuth, elevation, blend = CASES[name]
    preset = get_preset(preset_name)
    scene = Scene(preset.classification_for(), orbit_camera(volume, azimuth=azimuth, elevation=elevation),
                  shading=preset.shading, image_size=SIZE, sampling=Sampling(step=1.0, epsilon=0.05),
                  blend=blend or preset.blend)
    return np.asarray(Renderer(volume).render(scene).to_uint8())[..., :3]


@pytest.mark.parametrize("name", sorted(CASES))
def test_the_bundled_ct_renders_as_its_stored_reference(ct_volume, name):
    image = render_case(ct_volume, name)
    path = REFERENCE / f"{name}.png"
    if REGENERATE:
        Image.fromarray(image).save(path)
    reference = np.asarray(Image.open(path).convert("RGB"))
    assert reference.shape == image.shape
    # the reference shows the head: a real picture, not a blank one (a regenerated blank frame fails here)
    assert (reference.max(axis=2) > 40).mean() > 0.15
    difference = np.abs(image.astype(np.int16) - reference.astype(np.int16))
    off = (difference.max(axis=2) > PIXEL_TOLERANCE).mean()
    assert difference.mean() <= MEAN_TOLERANCE and off <= OFF_FRACTION, \
        f"{name}: mean difference {difference.mean():.3f} steps, {100 * off:.2f}% of pixels off by > {PIXEL_TOLERANCE}"


def test_the_tolerances_catch_a_small_change_of_the_scene(ct_volume):
    # the same bone scene turned by 3 degrees must fail the comparison with the stored picture
    from volrend import Renderer, Sampling, Scene, get_preset, orbit_camera

    preset = get_preset("ct-bone")
    scene = Scene(preset.classification_for(), orbit_camera(ct_volume, azimuth=33.0, elevation=10.0),
                  shading=preset.shading, image_size=SIZE, sampling=Sampling(step=1.0, epsilon=0.05))
    turned = np.asarray(Renderer(ct_volume).render(scene).to_uint8())[..., :3].astype(np.int16)
    reference = np.asarray(Image.open(REFERENCE / "ct_bone.png").convert("RGB")).astype(np.int16)
    difference = np.abs(turned - reference)
    assert difference.mean() > MEAN_TOLERANCE or (difference.max(axis=2) > PIXEL_TOLERANCE).mean() > OFF_FRACTION
