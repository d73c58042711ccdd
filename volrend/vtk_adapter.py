"""The VTK pipeline adapter: a ``VTKPythonAlgorithmBase`` around :class:`Renderer`.

``vtkImageData`` (scalar point data) in, an RGBA ``vtkImageData`` out.  Setters call
``Modified()``, so the pipeline re-executes only when the input or a parameter
changed; the wrapped :class:`~volrend.renderer.Renderer` lives as long as the input
does not change, so its cached stages (gradients, opacities, colors, pyramid) are
reused across executions.  With :meth:`VolrendImageSource.SetVTKRenderer` the camera
and image size come from a ``vtkRenderer``, so one renderer drives both a window and
the batch path.
"""

from __future__ import annotations

import numpy as np
from vtkmodules.util.numpy_support import numpy_to_vtk, vtk_to_numpy
from vtkmodules.util.vtkAlgorithm import VTKPythonAlgorithmBase
from vtkmodules.vtkCommonDataModel import vtkImageData
from vtkmodules.vtkCommonExecutionModel import vtkStreamingDemandDrivenPipeline

from .camera import Camera
from .errors import SceneError, VolumeError
from .renderer import Renderer
from .scene import Sampling, Scene, Shading
from .volume import Volume


def volume_from_vtk_image(image, **metadata) -> Volume:
    """Convert a ``vtkImageData`` with one-component point scalars into a Volume.

    Spacing, origin (including a non-zero extent start) and the direction matrix are
    kept.  VTK's index → physical map is ``origin + direction @ (spacing * ijk)`` with any
    non-singular direction: one whose columns are not orthonormal (a skewed grid, or
    columns that carry a scale) becomes a skewed Volume with the same map.
    ``metadata`` (units, modality, name ...) is passed to :class:`Volume`.
    """
    scalars = image.GetPointData().GetScalars()
    if scalars is None:
        raise VolumeError("vtkImageData has no point scalars")
    if scalars.GetNumberOfComponents() != 1:
        raise VolumeError(f"vtkImageData scalars have {scalars.GetNumberOfComponents()} components; "
                          "volrend renders one-component volumes")
    nx, ny, nz = image.GetDimensions()
    data = vtk_to_numpy(scalars).reshape(nz, ny, nx)
    dm = image.GetDirectionMatrix()
    direction = np.array([[dm.GetElement(r, c) for c in range(3)] for r in range(3)])
    spacing = np.array(image.GetSpacing())
    start = np.array(image.GetExtent()[0::2], dtype=np.float64)
    origin = np.array(image.GetOrigin()) + direction @ (spacing * start)
    if np.allclose(direction.T @ direction, np.eye(3), atol=1e-4):
        return Volume(data.copy(), spacing=tuple(spacing), origin=tuple(origin), direction=direction, **metadata)
    affine = np.eye(4)
    affine[:3, :3] = direction @ np.diag(spacing)
    affine[:3, 3] = origin
    return Volume(data.copy(), affine=affine, **metadata)


def volume_to_vtk_image(volume: Volume):
    """A ``vtkImageData`` holding ``volume``'s values (point scalars ``scalars``, float32)
    and its geometry: spacing, origin and direction matrix, so VTK's index → physical map
    equals the volume's :meth:`~Volume.index_to_world_matrix` (a skewed grid's direction
    is not orthonormal; VTK's image data accepts that, though some of its filters and
    mappers assume an orthonormal one).  :func:`volume_from_vtk_image` reads it back."""
    image = vtkImageData()
    nx, ny, nz = volume.dims
    image.SetDimensions(nx, ny, nz)
    image.SetSpacing(*volume.spacing)
    image.SetOrigin(*volume.origin)
    image.SetDirectionMatrix(*(float(v) for v in np.asarray(volume.direction).ravel()))
    scalars = numpy_to_vtk(volume.data.ravel(), deep=True)
    scalars.SetName("scalars")
    image.GetPointData().SetScalars(scalars)
    return image


class VolrendImageSource(VTKPythonAlgorithmBase):
    """Render the input volume with volrend; output an RGBA image.

    Output point data: ``RGBA`` (4 × uint8, the active scalars), ``rgba`` (4 ×
    float32) and ``depth`` (float32, ``inf`` where rays met nothing).  VTK images start
    at the bottom row, so rows are flipped from volrend's top-first images.

    Attributes
    ----------
    executions : int
        How many times ``RequestData`` ran.
    renderer : Renderer or None
        The core renderer for the current input (its ``counters`` show which stages
        were recomputed).
    """

    def __init__(self):
        super().__init__(nInputPorts=1, inputType="vtkImageData", nOutputPorts=1, outputType="vtkImageData")
        self._classification = None
        self._shading = Shading()
        self._camera = None
        self._size = (256, 256)
        self._sampling = Sampling()
        self._background = (0.0, 0.0, 0.0)
        self._vtk_renderer = None
        self._observers = []
        self._input_mtime = None
        self.renderer = None
        self.executions = 0
        self.last_image = None

    # ---------------------------------------------------------------- setters
    def SetClassification(self, classification):
        """RegionBoundaries or IsovalueContours."""
        self._classification = classification
        self.Modified()

    def SetShading(self, shading: Shading):
        self._shading = shading
        self.Modified()

    def SetCamera(self, camera: Camera):
        """A volrend Camera (ignored while a vtkRenderer is set)."""
        self._camera = camera
        self.Modified()

    def SetImageSize(self, width: int, height: int):
        self._size = (int(width), int(height))
        self.Modified()

    def SetSampling(self, sampling: Sampling):
        self._sampling = sampling
        self.Modified()

    def SetBackground(self, r, g, b):
        self._background = (float(r), float(g), float(b))
        self.Modified()

    def SetVTKRenderer(self, vtk_renderer):
        """Take camera and image size from ``vtk_renderer``; its camera's changes mark
        this algorithm modified."""
        for obj, tag in self._observers:
            obj.RemoveObserver(tag)
        self._observers = []
        self._vtk_renderer = vtk_renderer
        if vtk_renderer is not None:
            cam = vtk_renderer.GetActiveCamera()
            self._observers.append((cam, cam.AddObserver("ModifiedEvent", lambda *_: self.Modified())))
            win = vtk_renderer.GetRenderWindow()
            if win is not None:
                self._observers.append((win, win.AddObserver("WindowResizeEvent", lambda *_: self.Modified())))
        self.Modified()

    # ---------------------------------------------------------------- pipeline
    def _current_size(self):
        if self._vtk_renderer is not None:
            w, h = self._vtk_renderer.GetSize()
            if w > 0 and h > 0:
                return (w, h)
        return self._size

    def RequestInformation(self, request, inInfo, outInfo):
        w, h = self._current_size()
        info = outInfo.GetInformationObject(0)
        info.Set(vtkStreamingDemandDrivenPipeline.WHOLE_EXTENT(), (0, w - 1, 0, h - 1, 0, 0), 6)
        return 1

    def RequestUpdateExtent(self, request, inInfo, outInfo):
        # the whole volume is needed whatever part of the image is asked for
        info = inInfo[0].GetInformationObject(0)
        info.Set(vtkStreamingDemandDrivenPipeline.UPDATE_EXTENT(),
                 info.Get(vtkStreamingDemandDrivenPipeline.WHOLE_EXTENT()), 6)
        return 1

    def GetOutput(self):
        """The output ``vtkImageData``."""
        return self.GetOutputDataObject(0)

    def RequestData(self, request, inInfo, outInfo):
        self.executions += 1
        image = vtkImageData.GetData(inInfo[0])
        mtime = image.GetMTime()
        if self.renderer is None or mtime != self._input_mtime:
            self.renderer = Renderer(volume_from_vtk_image(image))
            self._input_mtime = mtime
        if self._classification is None:
            raise SceneError("VolrendImageSource: SetClassification was not called")
        if self._vtk_renderer is not None:
            camera = Camera.from_vtk(self._vtk_renderer.GetActiveCamera())
        elif self._camera is not None:
            camera = self._camera
        else:
            from .camera import orbit_camera

            camera = orbit_camera(self.renderer.volume)
        w, h = self._current_size()
        scene = Scene(self._classification, camera, shading=self._shading, image_size=(w, h),
                      sampling=self._sampling, background=self._background)
        img = self.renderer.render(scene)
        self.last_image = img
        out = vtkImageData.GetData(outInfo)
        out.SetDimensions(w, h, 1)
        out.SetExtent(0, w - 1, 0, h - 1, 0, 0)
        rgba_u8 = np.ascontiguousarray(np.concatenate(
            [img.to_uint8(), np.clip(np.rint(img.rgba[..., 3:] * 255), 0, 255).astype(np.uint8)], axis=2)[::-1])
        arr = numpy_to_vtk(rgba_u8.reshape(-1, 4), deep=True)
        arr.SetName("RGBA")
        out.GetPointData().SetScalars(arr)
        fl = numpy_to_vtk(np.ascontiguousarray(img.rgba[::-1]).reshape(-1, 4), deep=True)
        fl.SetName("rgba")
        out.GetPointData().AddArray(fl)
        dp = numpy_to_vtk(np.ascontiguousarray(img.depth[::-1]).ravel(), deep=True)
        dp.SetName("depth")
        out.GetPointData().AddArray(dp)
        return 1
