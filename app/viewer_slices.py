"""The viewer's slice viewports: axial, coronal and sagittal planes beside the 3-D view.

What is shown
-------------
Each view is a plane of the volume's own array, the one whose normal is closest to the
patient axis (S-I for axial, A-P for coronal, L-R for sagittal), found from
``volume.direction`` (the world directions of the i, j, k axes; world is patient LPS).
The plane's two in-plane array axes are laid out as radiology stations do:

* axial: the patient's left on the screen's right, anterior up (seen from the feet);
* coronal: the patient's left on the right, superior up (seen from the front);
* sagittal: posterior on the right, superior up (seen from the patient's left).

For a volume whose axes are the patient's (an axial CT, any direction that is a signed
permutation) these are exact reformats.  For an oblique volume they are still array
planes, not resampled to the patient axes: the orientation letters at the four edges
then name the true patient directions of the screen axes (e.g. ``"LP"``: mostly left, a
little posterior), computed from ``volume.direction`` as the controller does for the 3-D
view.  A volume not in a patient frame (modality EM or none) gets world axis names
instead (``+x``, ``-y``; views titled "z plane", "y plane", "x plane").  Voxel spacing is
kept, so the aspect ratio is right.

Values map to gray through the same window as the projections
(``(f - (L - W/2)) / W`` clipped to [0, 1]); the slices follow the knobs live.  A
crosshair marks one world point in every slice (and, as a small marker, in the 3-D
view): a click (left button, no drag) in the 3-D view puts it on the first visible
sample under the cursor (one ray cast: its depth), a click or drag in a slice moves it
within that slice (the other two slices follow), and the wheel over a slice steps
through its planes.
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import permutations

import numpy as np

#: each slice's normal patient axis (world x = L, y = P, z = S) and its screen right and up
PLANES = {
    "axial": (2, (1.0, 0.0, 0.0), (0.0, -1.0, 0.0)),
    "coronal": (1, (1.0, 0.0, 0.0), (0.0, 0.0, 1.0)),
    "sagittal": (0, (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)),
}
#: crosshair colours, one per plane (the line of a plane drawn in the other slices has its colour)
PLANE_COLORS = {"axial": (1.0, 0.35, 0.35), "coronal": (0.4, 0.9, 0.4), "sagittal": (1.0, 0.85, 0.3)}
PATIENT_LETTERS = (("L", "R"), ("P", "A"), ("S", "I"))
#: for volumes not in a patient frame (an electron-density map): the world axes' names
AXIS_LETTERS = (("+x", "-x"), ("+y", "-y"), ("+z", "-z"))
#: the views' titles for such volumes, by the world axis they are perpendicular to
AXIS_TITLES = {"axial": "z plane", "coronal": "y plane", "sagittal": "x plane"}
#: modalities whose world is patient LPS (as the controller's orientation labels)
PATIENT_MODALITIES = ("CT", "MR", "PT", "NM", "US", "CR", "DX", "XA")


def patient_letters(vector, names=PATIENT_LETTERS) -> str:
    """Patient direction letters of a world (LPS) vector, e.g. ``(1, 0, 0)`` → ``"L"``.

    The components above 30 % of the largest, largest first, at most two (as the
    controller labels the 3-D view's edges).  ``names``: the (positive, negative) name
    of each world axis (:data:`AXIS_LETTERS` gives ``"+x"``, ``"-y"`` ...).
    """
    v = np.asarray(vector, dtype=np.float64)
    order = np.argsort(-np.abs(v), kind="stable")
    top = np.abs(v).max()
    out = [names[a][0 if v[a] > 0 else 1] for a in order if abs(v[a]) > 0.3 * top]
    return "".join(out[:2])


def patient_axis_of_index_axes(direction) -> tuple:
    """For each index axis i, j, k: the patient (world) axis it runs closest to.

    A permutation ``(a_i, a_j, a_k)`` of ``(0, 1, 2)`` maximising the summed
    ``|cos|`` between each index axis (a column of ``direction``) and its patient axis,
    so every patient axis gets exactly one index axis even for obliques.
    """
    cosines = np.abs(np.asarray(direction, dtype=np.float64))  # [world, index]
    return max(permutations(range(3)), key=lambda p: sum(cosines[p[a], a] for a in range(3)))


@dataclass(frozen=True)
class SlicePlane:
    """One slice view's geometry: which array plane, and how it sits on the screen.

    Attributes
    ----------
    name : str
        ``"axial"``, ``"coronal"`` or ``"sagittal"``.
    normal : int
        The index axis (0 = i, 1 = j, 2 = k) the plane is perpendicular to.
    horizontal, vertical : int
        The index axes along the screen's x and y.
    horizontal_sign, vertical_sign : int
        +1 where the index grows to the right / up, -1 where it is flipped.
    dims : (3,) int
        The volume's (nx, ny, nz).
    spacing : (3,) float
        Voxel size along i, j, k (world units).
    right, up : (3,) float
        World (LPS) directions of the screen's right and up.
    """

    name: str
    normal: int
    horizontal: int
    vertical: int
    horizontal_sign: int
    vertical_sign: int
    dims: tuple
    spacing: tuple
    right: tuple
    up: tuple

    @property
    def count(self) -> int:
        """Number of planes along the normal."""
        return int(self.dims[self.normal])

    @property
    def pixel_size(self) -> tuple:
        """Screen pixel size (world units) along x and y."""
        return float(self.spacing[self.horizontal]), float(self.spacing[self.vertical])

    @property
    def shape(self) -> tuple:
        """The displayed image's (rows, columns)."""
        return int(self.dims[self.vertical]), int(self.dims[self.horizontal])

    def image(self, data, index: int) -> np.ndarray:
        """Plane ``index`` along the normal of ``data`` (nz, ny, nx), as (rows, columns) float32.

        Row 0 is the bottom of the screen, column 0 the left (VTK's image order).
        """
        plane = np.take(data, int(index), axis=2 - self.normal)  # array axes are (k, j, i)
        rest = [a for a in (2, 1, 0) if a != self.normal]  # index axes left in the 2-D array, in order
        if rest.index(self.vertical) != 0:
            plane = plane.T
        if self.vertical_sign < 0:
            plane = plane[::-1]
        if self.horizontal_sign < 0:
            plane = plane[:, ::-1]
        return np.ascontiguousarray(plane, dtype=np.float32)

    def letters(self, names=PATIENT_LETTERS) -> dict:
        """Orientation letters at the view's edges: ``{"left", "right", "top", "bottom"}``.

        ``names``: as :func:`patient_letters` (:data:`AXIS_LETTERS` outside a patient frame).
        """
        right, up = np.asarray(self.right), np.asarray(self.up)
        return {"right": patient_letters(right, names), "left": patient_letters(-right, names),
                "top": patient_letters(up, names), "bottom": patient_letters(-up, names)}

    def to_screen(self, index) -> tuple:
        """Continuous voxel index (i, j, k) → (column, row, plane) of this view."""
        index = np.asarray(index, dtype=np.float64)
        across, up = index[self.horizontal], index[self.vertical]
        column = across if self.horizontal_sign > 0 else self.dims[self.horizontal] - 1 - across
        row = up if self.vertical_sign > 0 else self.dims[self.vertical] - 1 - up
        return float(column), float(row), float(index[self.normal])

    def to_index(self, column: float, row: float, plane: float) -> np.ndarray:
        """(column, row, plane) of this view → continuous voxel index (i, j, k), (3,) float64."""
        index = np.empty(3)
        index[self.horizontal] = column if self.horizontal_sign > 0 else self.dims[self.horizontal] - 1 - column
        index[self.vertical] = row if self.vertical_sign > 0 else self.dims[self.vertical] - 1 - row
        index[self.normal] = plane
        return index


def slice_planes(volume) -> dict:
    """The three views of a volume: ``{"axial": SlicePlane, "coronal": ..., "sagittal": ...}``."""
    direction = np.asarray(volume.direction, dtype=np.float64)
    patient_axis = patient_axis_of_index_axes(direction)
    planes = {}
    for name, (normal_axis, screen_right, screen_up) in PLANES.items():
        normal = patient_axis.index(normal_axis)
        in_plane = [a for a in range(3) if a != normal]
        # the in-plane axis running closest to the screen's right goes across
        across = [abs(direction[:, a] @ screen_right) for a in in_plane]
        horizontal = in_plane[int(np.argmax(across))]
        vertical = in_plane[1 - int(np.argmax(across))]
        h_sign = 1 if direction[:, horizontal] @ screen_right >= 0 else -1
        v_sign = 1 if direction[:, vertical] @ screen_up >= 0 else -1
        planes[name] = SlicePlane(name, normal, horizontal, vertical, h_sign, v_sign, tuple(volume.dims),
                                  tuple(volume.spacing), tuple(h_sign * direction[:, horizontal]),
                                  tuple(v_sign * direction[:, vertical]))
    return planes


def world_to_index(volume, point) -> np.ndarray:
    """World point → continuous voxel index (i, j, k), (3,) float64."""
    m = volume.world_to_index_matrix()
    return m[:3, :3] @ np.asarray(point, dtype=np.float64) + m[:3, 3]


def index_to_world(volume, index) -> np.ndarray:
    """Continuous voxel index (i, j, k) → world point, (3,) float64."""
    m = volume.index_to_world_matrix()
    return m[:3, :3] @ np.asarray(index, dtype=np.float64) + m[:3, 3]


def clamp_index(volume, index) -> np.ndarray:
    """A continuous index clamped into the voxel centres' box ``[0, n - 1]``."""
    return np.clip(np.asarray(index, dtype=np.float64), 0.0, np.asarray(volume.dims, dtype=np.float64) - 1.0)


def pick_point(renderer, scene, column: int, row: int):
    """The first visible sample under an image pixel, in world coordinates, or None.

    Casts the one ray of pixel (``column``, ``row``) (row 0 at the top, as
    ``Image.rgba``) through ``scene`` and goes along it to its depth (the perpendicular
    distance from the camera plane of the first sample with α > 0; for MIP/MinIP the
    chosen sample).

    Parameters
    ----------
    renderer : volrend.Renderer
    scene : volrend.Scene
    column, row : int
        Pixel in ``scene.image_size``.

    Returns
    -------
    (3,) float64 or None
        None where the ray meets nothing.
    """
    width, height = scene.image_size
    if not (0 <= column < width and 0 <= row < height):
        return None
    _, depth, _ = renderer.cast(scene, np.array([int(row) * width + int(column)]))
    distance = float(depth[0])
    if not np.isfinite(distance):
        return None
    camera = scene.camera
    forward, right, up = camera.basis()
    half_width, half_height = camera.half_extents(width, height)
    u = (column + 0.5) / width * 2.0 - 1.0
    v = 1.0 - (row + 0.5) / height * 2.0
    offset = u * half_width * right + v * half_height * up
    if camera.parallel_projection:
        origin, ray = np.asarray(camera.position) + offset, forward
    else:
        origin, ray = np.asarray(camera.position), forward + offset
        ray = ray / np.linalg.norm(ray)
    return origin + ray * distance / float(ray @ forward)


class SliceViews:
    """Three slice viewports and the 3-D crosshair marker in the viewer's window.

    Parameters
    ----------
    render_window : vtkRenderWindow
    scene_renderer : vtkRenderer
        The 3-D view (the marker goes there).
    controller : ViewerController
        Read on every :meth:`update`: volume, level, width.

    Attributes
    ----------
    point : (3,) float64
        The crosshair's world position (starts at the volume's centre).
    renderers : dict
        Plane name → its vtkRenderer.
    """

    def __init__(self, render_window, scene_renderer, controller):
        import vtk

        self.window = render_window
        self.scene_renderer = scene_renderer
        self.c = controller
        self.volume = None
        self.planes = {}
        self.point = np.asarray(controller.volume.center, dtype=np.float64)
        self.renderers, self.textures, self.lines, self.labels = {}, {}, {}, {}
        self.visible = False
        self._state = {}
        for name in PLANES:
            renderer = vtk.vtkRenderer()
            renderer.SetLayer(0)
            renderer.InteractiveOff()
            renderer.SetBackground(0.0, 0.0, 0.0)
            renderer.GetActiveCamera().ParallelProjectionOn()
            texture = vtk.vtkImageData()
            actor = vtk.vtkImageActor()
            actor.GetMapper().SetInputData(texture)
            renderer.AddActor(actor)
            lines = {}
            for other in PLANES:
                if other == name:
                    continue
                source = vtk.vtkLineSource()
                mapper = vtk.vtkPolyDataMapper()
                mapper.SetInputConnection(source.GetOutputPort())
                line = vtk.vtkActor()
                line.SetMapper(mapper)
                line.GetProperty().SetColor(*PLANE_COLORS[other])
                line.GetProperty().SetLineWidth(1.5)
                line.GetProperty().SetOpacity(0.8)
                renderer.AddActor(line)
                lines[other] = source
            labels = {}
            for edge, (x, y, horizontal, vertical) in {
                    "left": (0.02, 0.5, "Left", "Centered"), "right": (0.98, 0.5, "Right", "Centered"),
                    "top": (0.5, 0.98, "Centered", "Top"), "bottom": (0.5, 0.02, "Centered", "Bottom"),
                    "title": (0.02, 0.98, "Left", "Top")}.items():
                text = vtk.vtkTextActor()
                prop = text.GetTextProperty()
                prop.SetFontSize(14 if edge != "title" else 11)
                prop.SetColor(*((1.0, 1.0, 0.3) if edge != "title" else PLANE_COLORS[name]))
                prop.SetBold(edge != "title")
                getattr(prop, f"SetJustificationTo{horizontal}")()
                getattr(prop, f"SetVerticalJustificationTo{vertical}")()
                text.GetPositionCoordinate().SetCoordinateSystemToNormalizedViewport()
                text.SetPosition(x, y)
                renderer.AddViewProp(text)
                labels[edge] = text
            renderer.SetDraw(False)
            self.renderers[name], self.textures[name], self.lines[name], self.labels[name] = (
                renderer, texture, lines, labels)
        # the 3-D marker: a small cross through the point, drawn over the volume
        cross = vtk.vtkAppendPolyData()
        self._cross_sources = []
        for _ in range(3):
            source = vtk.vtkLineSource()
            cross.AddInputConnection(source.GetOutputPort())
            self._cross_sources.append(source)
        mapper = vtk.vtkPolyDataMapper()
        mapper.SetInputConnection(cross.GetOutputPort())
        self.marker = vtk.vtkActor()
        self.marker.SetMapper(mapper)
        self.marker.GetProperty().SetColor(1.0, 0.35, 1.0)  # magenta: apart from the cyan box, yellow light
        self.marker.GetProperty().SetLineWidth(3.0)
        self.marker.SetVisibility(False)
        self.marker.PickableOff()
        scene_renderer.AddActor(self.marker)

    # ------------------------------------------------------------------ layout
    def show(self, viewports):
        """Show the slices in ``{name: viewport}``, or hide them (None)."""
        self.visible = viewports is not None
        for name, renderer in self.renderers.items():
            if self.visible:
                renderer.SetViewport(*viewports[name])
                if not self.window.HasRenderer(renderer):
                    self.window.AddRenderer(renderer)
            renderer.SetDraw(self.visible)
        self.marker.SetVisibility(self.visible)
        self._state = {}

    # ------------------------------------------------------------------ the crosshair
    def set_point(self, point):
        """Move the crosshair to a world point (clamped into the volume)."""
        volume = self.c.volume
        self.point = index_to_world(volume, clamp_index(volume, world_to_index(volume, point)))
        self._state = {}

    def index(self) -> np.ndarray:
        """The crosshair's continuous voxel index (i, j, k)."""
        return clamp_index(self.c.volume, world_to_index(self.c.volume, self.point))

    def plane_index(self, name) -> int:
        """The plane the view ``name`` shows (the crosshair's, rounded)."""
        plane = self.planes[name]
        return int(np.clip(np.rint(self.index()[plane.normal]), 0, plane.count - 1))

    def view_at(self, name, display_x: float, display_y: float):
        """Move the crosshair to display pixel (x, y) (y up) in the view ``name``."""
        renderer = self.renderers[name]
        renderer.SetDisplayPoint(float(display_x), float(display_y), 0.0)
        renderer.DisplayToWorld()
        x, y, _, w = renderer.GetWorldPoint()
        plane = self.planes[name]
        size_x, size_y = plane.pixel_size
        index = plane.to_index((x / w) / size_x, (y / w) / size_y, self.index()[plane.normal])
        self.set_point(index_to_world(self.c.volume, clamp_index(self.c.volume, index)))

    def step(self, name, planes: int):
        """Move the crosshair ``planes`` planes along the view's normal (the wheel)."""
        plane = self.planes[name]
        index = self.index()
        index[plane.normal] = np.clip(np.rint(index[plane.normal]) + planes, 0, plane.count - 1)
        self.set_point(index_to_world(self.c.volume, index))

    # ------------------------------------------------------------------ drawing
    def update(self):
        """Redraw the views whose plane, window, volume or size changed; True if any did."""
        if not self.visible:
            return False
        volume = self.c.volume
        if volume is not self.volume:
            self.volume, self.planes, self._state = volume, slice_planes(volume), {}
            self._images = {}
        changed = False
        index = self.index()
        for name, plane in self.planes.items():
            renderer = self.renderers[name]
            size = tuple(int(v) for v in renderer.GetSize())
            plane_number = self.plane_index(name)
            state = (plane_number, self.c.level, self.c.width, size, tuple(index))
            if self._state.get(name) == state:
                continue
            changed = True
            old = self._state.get(name)
            self._state[name] = state
            if old is None or old[0] != plane_number or name not in self._images:
                self._images[name] = plane.image(volume.data, plane_number)
            self._upload(name, self._images[name])
            self._fit_camera(name, size)
            self._draw_crosshair(name, index)
            patient = volume.modality.upper() in PATIENT_MODALITIES
            letters = plane.letters(PATIENT_LETTERS if patient else AXIS_LETTERS)
            for edge in ("left", "right", "top", "bottom"):
                self.labels[name][edge].SetInput(letters[edge])
            title = name if patient else AXIS_TITLES[name]
            self.labels[name]["title"].SetInput(f"{title} {plane_number + 1}/{plane.count}")
        self._place_marker()
        return changed

    def gray(self, values) -> np.ndarray:
        """Values through the window to gray, uint8 (the projections' mapping)."""
        from volrend.rays.projection import window_gray

        return np.rint(window_gray(values, (self.c.level, self.c.width)) * 255.0).astype(np.uint8)

    def _upload(self, name, values):
        from vtkmodules.util.numpy_support import numpy_to_vtk

        plane = self.planes[name]
        rows, columns = values.shape
        array = numpy_to_vtk(self.gray(values).ravel(), deep=True)
        array.SetName("gray")
        texture = self.textures[name]
        texture.SetDimensions(columns, rows, 1)
        texture.SetSpacing(*plane.pixel_size, 1.0)
        texture.GetPointData().SetScalars(array)
        texture.Modified()

    def _fit_camera(self, name, size):
        plane = self.planes[name]
        rows, columns = plane.shape
        size_x, size_y = plane.pixel_size
        width, height = columns * size_x, rows * size_y
        centre = ((columns - 1) * size_x / 2.0, (rows - 1) * size_y / 2.0)
        aspect = size[0] / max(size[1], 1)
        camera = self.renderers[name].GetActiveCamera()
        camera.SetFocalPoint(*centre, 0.0)
        camera.SetPosition(*centre, 10.0 * max(width, height))
        camera.SetViewUp(0, 1, 0)
        camera.SetParallelScale(0.5 * max(height, width / max(aspect, 1e-6)) * 1.04)
        self.renderers[name].ResetCameraClippingRange()

    def _draw_crosshair(self, name, index):
        plane = self.planes[name]
        column, row, _ = plane.to_screen(index)
        size_x, size_y = plane.pixel_size
        rows, columns = plane.shape
        x, y = column * size_x, row * size_y
        left, right = -0.5 * size_x, (columns - 0.5) * size_x
        bottom, top = -0.5 * size_y, (rows - 0.5) * size_y
        for other, source in self.lines[name].items():
            # the other plane's line: vertical if that plane's normal runs across this view
            if self.planes[other].normal == plane.horizontal:
                source.SetPoint1(x, bottom, 1.0)
                source.SetPoint2(x, top, 1.0)
            else:
                source.SetPoint1(left, y, 1.0)
                source.SetPoint2(right, y, 1.0)

    def _place_marker(self):
        arm = 0.04 * self.c.volume.diagonal
        for axis, source in enumerate(self._cross_sources):
            offset = np.zeros(3)
            offset[axis] = arm
            source.SetPoint1(*(self.point - offset))
            source.SetPoint2(*(self.point + offset))
