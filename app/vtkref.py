"""Reference renderings with VTK's own CPU ray caster, for comparisons and benchmarks.

``vtkFixedPointVolumeRayCastMapper`` is what a VTK user would otherwise pick on a
machine without a GPU.  These helpers set it up with the same camera, image size,
sample distance, interpolation and shading as a volrend scene, and give it volrend's own
opacity volume as input (an identity opacity map), so both cast through exactly the same
opacities.  VTK's OpenGL window is needed even for the CPU mapper; a
missing GL library crashes the process, so callers that may lack one run these in a
subprocess.
"""

from __future__ import annotations

import os
import time

import numpy as np

os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")


def _image_data(array_zyx: np.ndarray, volume):
    import vtk
    from vtkmodules.util.numpy_support import numpy_to_vtk

    img = vtk.vtkImageData()
    nz, ny, nx = array_zyx.shape
    img.SetDimensions(nx, ny, nz)
    img.SetSpacing(*volume.spacing)
    img.SetOrigin(0.0, 0.0, 0.0)
    arr = numpy_to_vtk(np.ascontiguousarray(array_zyx, dtype=np.float32).ravel(), deep=True)
    arr.SetName("scalars")
    img.GetPointData().SetScalars(arr)
    return img


class FixedPointReference:
    """A reusable offscreen VTK scene around ``vtkFixedPointVolumeRayCastMapper``.

    Parameters
    ----------
    volume : volrend.Volume
        Geometry (and, unless ``scalars`` is given, values) of the input.
    scalars : (nz, ny, nx) array, optional
        Values to render instead of ``volume.data`` (e.g. volrend's own opacity volume,
        to compare geometry with exactly the same opacity).
    size : (width, height)
    sample_distance : float
        World units between samples (volrend's step times the finest spacing).
    threads : int
        Threads of the mapper.
    """

    def __init__(self, volume, size, sample_distance, scalars=None, threads=2):
        import vtk

        self.volume = volume
        self.size = tuple(size)
        self.image = _image_data(volume.data if scalars is None else scalars, volume)
        mapper = vtk.vtkFixedPointVolumeRayCastMapper()
        mapper.SetInputData(self.image)
        mapper.SetSampleDistance(float(sample_distance))
        mapper.SetInteractiveSampleDistance(float(sample_distance))
        mapper.AutoAdjustSampleDistancesOff()
        mapper.LockSampleDistanceToInputSpacingOff()
        mapper.SetImageSampleDistance(1.0)
        mapper.SetNumberOfThreads(int(threads))
        self.mapper = mapper
        self.prop = vtk.vtkVolumeProperty()
        self.prop.SetInterpolationTypeToLinear()
        self.actor = vtk.vtkVolume()
        self.actor.SetMapper(mapper)
        self.actor.SetProperty(self.prop)
        # The fixed-point mapper ignores vtkImageData's direction matrix: place the
        # volume with the actor's matrix instead (world = origin + direction @ (spacing * ijk)).
        placement = vtk.vtkMatrix4x4()
        for r in range(3):
            for c in range(3):
                placement.SetElement(r, c, float(volume.direction[r, c]))
            placement.SetElement(r, 3, float(volume.origin[r]))
        self.actor.SetUserMatrix(placement)
        self.renderer = vtk.vtkRenderer()
        self.renderer.AddVolume(self.actor)
        self.renderer.SetBackground(0, 0, 0)
        self.renderer.AutomaticLightCreationOff()
        self.window = vtk.vtkRenderWindow()
        self.window.SetOffScreenRendering(1)
        self.window.SetSize(*self.size)
        self.window.AddRenderer(self.renderer)

    def set_opacity_identity(self, unit_distance):
        """Scalars are opacities already: a linear 0→0, 1→1 opacity map, no shading."""
        import vtk

        otf = vtk.vtkPiecewiseFunction()
        otf.AddPoint(0.0, 0.0)
        otf.AddPoint(1.0, 1.0)
        ctf = vtk.vtkColorTransferFunction()
        ctf.AddRGBPoint(0.0, 1.0, 1.0, 1.0)
        ctf.AddRGBPoint(1.0, 1.0, 1.0, 1.0)
        self.prop.SetScalarOpacity(otf)
        self.prop.SetColor(ctf)
        self.prop.SetScalarOpacityUnitDistance(float(unit_distance))
        self.prop.ShadeOff()

    def set_projection(self, blend, window):
        """An intensity projection (``"mip"`` or ``"minip"``) of the raw scalars, mapped
        to gray through the (level, width) window: VTK's maximum/minimum intensity blend
        modes with a gray ramp over the window and full opacity, unshaded.  The
        fixed-point mapper has no average mode (only additive): ``"average"`` is a
        ValueError."""
        import vtk

        modes = {"mip": self.mapper.SetBlendModeToMaximumIntensity,
                 "minip": self.mapper.SetBlendModeToMinimumIntensity}
        if blend not in modes:
            raise ValueError(f"vtkFixedPointVolumeRayCastMapper has no {blend!r} blend mode; it has: mip, minip")
        modes[blend]()
        level, width = window
        lo, hi = level - 0.5 * width, level + 0.5 * width
        low, high = (float(v) for v in self.image.GetScalarRange())
        ctf = vtk.vtkColorTransferFunction()
        ctf.AddRGBPoint(min(low, lo), 0.0, 0.0, 0.0)
        ctf.AddRGBPoint(lo, 0.0, 0.0, 0.0)
        ctf.AddRGBPoint(hi, 1.0, 1.0, 1.0)
        ctf.AddRGBPoint(max(high, hi), 1.0, 1.0, 1.0)
        otf = vtk.vtkPiecewiseFunction()
        otf.AddPoint(min(low, lo), 1.0)
        otf.AddPoint(max(high, hi), 1.0)
        self.prop.SetColor(ctf)
        self.prop.SetScalarOpacity(otf)
        self.prop.ShadeOff()

    def set_shading(self, shading):
        """Phong coefficients and the scene's lights as VTK camera or scene lights."""
        import vtk

        self.prop.ShadeOn()
        self.prop.SetAmbient(shading.ambient)
        self.prop.SetDiffuse(shading.diffuse)
        self.prop.SetSpecular(shading.specular)
        self.prop.SetSpecularPower(shading.specular_power)
        self.renderer.RemoveAllLights()
        for light in shading.lights:
            vl = vtk.vtkLight()
            vl.SetColor(*light.color)
            vl.SetPositional(False)
            if light.follow_camera:
                vl.SetLightTypeToCameraLight()
                vl.SetPosition(*light.direction)
                vl.SetFocalPoint(0.0, 0.0, 0.0)
            else:
                vl.SetLightTypeToSceneLight()
                vl.SetPosition(*light.direction)
                vl.SetFocalPoint(0.0, 0.0, 0.0)
            self.renderer.AddLight(vl)

    def render(self, camera):
        """Render with a volrend ``Camera``.

        Returns
        -------
        rgba : (height, width, 4) uint8, row 0 at the top
        ms : float
            Wall time of the render call.
        """
        from vtkmodules.util.numpy_support import vtk_to_numpy
        import vtk

        vcam = self.renderer.GetActiveCamera()
        camera.to_vtk(vcam)
        self.renderer.ResetCameraClippingRange()
        t = time.perf_counter()
        self.window.Render()
        ms = 1e3 * (time.perf_counter() - t)
        grab = vtk.vtkWindowToImageFilter()
        grab.SetInput(self.window)
        grab.SetInputBufferTypeToRGBA()
        grab.ReadFrontBufferOff()
        grab.Update()
        out = grab.GetOutput()
        w, h, _ = out.GetDimensions()
        arr = vtk_to_numpy(out.GetPointData().GetScalars()).reshape(h, w, -1)[::-1]
        return np.ascontiguousarray(arr), ms
