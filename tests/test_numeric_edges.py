"""Numeric edge cases of classification (issue 19): eq. 2.2's first branch on plateaus,
constant volumes at large values, value ranges too narrow for a table scale."""

import numpy as np
import pytest

from volrend import Renderer, Scene, orbit_camera
from volrend.classify import build_color_lut, build_opacity_lut, isovalue_opacity, lookup_opacity
from volrend.scene import IsovalueContours, Isosurface, RegionBoundaries, Tissue
from volrend.volume import Volume


def test_a_plateau_at_the_isovalue_in_mid_range_gets_its_opacity():
    # eq. 2.2: f = fv and |∇f| = 0 gives αv; the plateau value sits between table rows
    cls = IsovalueContours((Isosurface(37.3, 0.8, 1.0),))
    assert isovalue_opacity(37.3, 0.0, 37.3, 0.8, 1.0) == pytest.approx(0.8)
    lut, v0, vs, gs = build_opacity_lut(cls, (0.0, 100.0), 10.0, 5.0, bins=(4096, 64))
    f = np.full((1, 1, 3), 37.3, np.float32)
    g = np.zeros_like(f)
    assert lookup_opacity(f, g, lut, v0, vs, gs)[0, 0, 0] == pytest.approx(0.8, abs=1e-6)
    # and off the isovalue a flat region stays transparent
    assert lookup_opacity(f + 5.0, g, lut, v0, vs, gs)[0, 0, 0] == 0.0
    # rendered: a cube of constant value fv inside a zero volume is not transparent inside
    data = np.zeros((12, 12, 12), np.float32)
    data[2:10, 2:10, 2:10] = 37.3
    data[0, 0, 0] = 100.0  # the value range reaches 100: fv is mid-range
    img = Renderer(Volume(data)).render(Scene(cls, orbit_camera(Volume(data)), image_size=(16, 16)))
    assert img.rgba[8, 8, 3] >= 0.95  # the ray through the plateau reaches the termination opacity


@pytest.mark.parametrize("value", [1e16, -3e17, 1e30])
def test_a_constant_volume_at_a_large_value_builds_its_tables(value):
    for cls in (IsovalueContours((Isosurface(value, 0.5, 1.0),)),
                RegionBoundaries((Tissue(value - abs(value), 0.0), Tissue(value + abs(value), 1.0)))):
        lut, v0, vs, gs = build_opacity_lut(cls, (value, value), 0.0, 1.0)
        assert lut.shape[0] == 2 and np.isfinite(vs) and vs > 0
        clut, c0, cs = build_color_lut(cls, (value, value))
        assert np.isfinite(cs) and np.all(np.isfinite(clut))


def test_a_range_too_narrow_for_a_table_scale_is_handled_as_constant():
    lut, v0, vs, gs = build_opacity_lut(IsovalueContours((Isosurface(1.0, 0.5, 1.0),)), (1.0, 1.0 + 1e-300),
                                        1.0, 1.0)
    assert np.isfinite(vs) and lut.shape[0] == 2
