"""The camera follows VTK's conventions."""

import numpy as np
import pytest
import vtk

from volrend.camera import Camera, orbit_camera
from volrend.errors import SceneError
from volrend.volume import Volume


def _vtk_cam(cam):
    v = vtk.vtkCamera()
    cam.to_vtk(v)
    return v


@pytest.mark.parametrize("az, el", [(30, 0), (0, 25), (-70, 40), (200, -60)])
def test_orbit_matches_vtk_azimuth_elevation(az, el):
    cam = Camera(position=(1, -50, 3), focal_point=(1, 2, 3), view_up=(0, 0, 1))
    v = _vtk_cam(cam)
    v.Azimuth(az)
    v.Elevation(el)
    v.OrthogonalizeViewUp()
    ours = cam.azimuth(az).elevation(el)
    np.testing.assert_allclose(ours.position, v.GetPosition(), atol=1e-9)
    np.testing.assert_allclose(ours.basis()[2], v.GetViewUp(), atol=1e-9)


def test_zoom_matches_vtk():
    for parallel in (True, False):
        cam = Camera(position=(0, 0, 10), focal_point=(0, 0, 0), parallel_projection=parallel,
                     parallel_scale=4.0, view_angle=30.0)
        v = _vtk_cam(cam)
        v.Zoom(2.0)
        z = cam.zoom(2.0)
        assert z.parallel_scale == pytest.approx(v.GetParallelScale())
        if not parallel:
            # VTK's Zoom for perspective halves the view angle; ours keeps the image
            # magnified by exactly 2 (tangent halved); both are close for small angles
            assert np.tan(np.radians(z.view_angle) / 2) == pytest.approx(np.tan(np.radians(15)) / 2)


def test_vtk_round_trip():
    cam = Camera(position=(1, 2, 3), focal_point=(4, 5, 7), view_up=(0, 1, 0), parallel_projection=False,
                 view_angle=42.0)
    back = Camera.from_vtk(_vtk_cam(cam))
    assert back == cam


def test_orbit_camera_frames_the_volume():
    vol = Volume(np.zeros((10, 20, 30)), spacing=(1, 1, 2))
    cam = orbit_camera(vol)
    np.testing.assert_allclose(cam.focal_point, vol.center)
    assert cam.parallel_scale == pytest.approx(vol.diagonal / 2)
    fwd, right, up = cam.basis()
    np.testing.assert_allclose(fwd, [0, 1, 0], atol=1e-12)
    np.testing.assert_allclose(up, [0, 0, 1], atol=1e-12)


@pytest.mark.parametrize("kwargs, message", [
    ({"position": (0, 0, 0), "focal_point": (0, 0, 0)}, "coincide"),
    ({"view_up": (0, 0, 1), "position": (0, 0, 5)}, "parallel"),
    ({"parallel_scale": 0}, "parallel_scale"),
    ({"view_angle": 180}, "view_angle"),
    ({"position": (0, np.nan, 1)}, "finite"),
])
def test_bad_cameras(kwargs, message):
    with pytest.raises(SceneError, match=message):
        Camera(**kwargs)
