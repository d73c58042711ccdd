"""The VTK adapter: executes only when needed and reuses the cached stages."""

import numpy as np
import pytest
import vtk
from vtkmodules.util.numpy_support import numpy_to_vtk, vtk_to_numpy

from volrend.camera import Camera, orbit_camera
from volrend import Renderer
from volrend.scene import Isosurface, IsovalueContours, Light, Scene, Shading
from volrend.vtk_adapter import VolrendImageSource, volume_from_vtk_image

from phantoms import sphere_phantom


def _vtk_image(vol):
    img = vtk.vtkImageData()
    nz, ny, nx = vol.shape
    img.SetDimensions(nx, ny, nz)
    img.SetSpacing(*vol.spacing)
    img.SetOrigin(*vol.origin)
    img.GetPointData().SetScalars(numpy_to_vtk(vol.data.ravel(), deep=True))
    return img


@pytest.fixture
def pipeline():
    vol = sphere_phantom(20, spacing=(1.0, 1.0, 1.5))
    src = vtk.vtkTrivialProducer()
    src.SetOutput(_vtk_image(vol))
    alg = VolrendImageSource()
    alg.SetInputConnection(src.GetOutputPort())
    alg.SetClassification(IsovalueContours((Isosurface(50.0, 0.8, 1.0, color=(1, 0.5, 0.2)),)))
    # world-fixed light and no specular: colors do not depend on the camera
    alg.SetShading(Shading(specular=0.0, lights=(Light(direction=(0, -1, 1), follow_camera=False),)))
    alg.SetImageSize(24, 20)
    alg.SetCamera(orbit_camera(vol))
    return vol, src, alg


def test_output_is_rgba_image_matching_the_core(pipeline):
    vol, _, alg = pipeline
    alg.Update()
    out = alg.GetOutput()
    assert out.GetDimensions() == (24, 20, 1)
    rgba = vtk_to_numpy(out.GetPointData().GetArray("RGBA")).reshape(20, 24, 4)[::-1]
    core = Renderer(vol).render(Scene(alg._classification, orbit_camera(vol), shading=alg._shading,
                                      image_size=(24, 20)))
    np.testing.assert_array_equal(rgba[..., :3], core.to_uint8())
    depth = vtk_to_numpy(out.GetPointData().GetArray("depth")).reshape(20, 24)[::-1]
    np.testing.assert_array_equal(depth, core.depth)


def test_executes_only_when_modified_and_reuses_stages(pipeline):
    vol, src, alg = pipeline
    alg.Update()
    assert alg.executions == 1
    alg.Update()
    assert alg.executions == 1  # nothing changed: no execution
    counters = alg.renderer.counters
    assert counters["gradient"] == 1 and counters["opacity"] == 1 and counters["color"] == 1
    # camera move: rays only
    alg.SetCamera(orbit_camera(vol, azimuth=40))
    alg.Update()
    assert alg.executions == 2
    assert counters["gradient"] == 1 and counters["opacity"] == 1 and counters["color"] == 1
    assert alg.last_image.stats["stages"]["color"] == "reused"
    # window change: new opacity table and opacities, never gradients
    alg.SetClassification(alg._classification.with_window(55.0, 1.0))
    alg.Update()
    assert alg.executions == 3
    assert counters["gradient"] == 1 and counters["opacity_lut"] == 2 and counters["opacity"] == 2
    # new input data: everything again
    src.SetOutput(_vtk_image(sphere_phantom(20, radius=0.3)))
    alg.Update()
    assert alg.executions == 4 and alg.renderer.counters["gradient"] == 1
    assert alg.renderer is not None and alg.renderer.volume.shape == (20, 20, 20)


def test_camera_and_size_from_a_vtk_renderer(pipeline):
    vol, _, alg = pipeline
    ren = vtk.vtkRenderer()
    win = vtk.vtkRenderWindow()
    win.SetOffScreenRendering(1)
    win.AddRenderer(ren)
    win.SetSize(30, 22)
    orbit_camera(vol, azimuth=25).to_vtk(ren.GetActiveCamera())
    alg.SetVTKRenderer(ren)
    alg.Update()
    assert alg.GetOutput().GetDimensions() == (30, 22, 1)
    n = alg.executions
    alg.Update()
    assert alg.executions == n
    ren.GetActiveCamera().Azimuth(10)  # moving the VTK camera marks the algorithm modified
    alg.Update()
    assert alg.executions == n + 1
    expected = Camera.from_vtk(ren.GetActiveCamera())
    np.testing.assert_allclose(alg.last_image.stats["rays"], 30 * 22)
    assert expected.position == Camera.from_vtk(ren.GetActiveCamera()).position


def test_volume_from_vtk_image_keeps_geometry():
    img = vtk.vtkImageData()
    img.SetExtent(2, 5, 0, 2, 1, 2)
    img.SetSpacing(0.5, 1.0, 2.0)
    img.SetOrigin(10, 20, 30)
    img.SetDirectionMatrix(0, -1, 0, 1, 0, 0, 0, 0, 1)
    vals = np.arange(4 * 3 * 2, dtype=np.int16)
    img.GetPointData().SetScalars(numpy_to_vtk(vals, deep=True))
    vol = volume_from_vtk_image(img)
    assert vol.dims == (4, 3, 2)
    np.testing.assert_array_equal(vol.data.ravel(), vals)
    # index (0,0,0) of the volume is VTK's point (2, 0, 1)
    d = np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1]], float)
    np.testing.assert_allclose(vol.origin, np.array([10, 20, 30]) + d @ (np.array([0.5, 1.0, 2.0]) * [2, 0, 1]))
    world = vol.index_to_world_matrix() @ [1, 0, 0, 1]
    np.testing.assert_allclose(world[:3] - vol.origin, [0, 0.5, 0])
