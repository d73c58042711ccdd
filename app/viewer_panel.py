"""The viewer's transfer-function panel: the data's histogram with the classification over it.

The panel is a small RGB image (numpy, uploaded to a ``vtkImageData`` texture in a
viewport of its own) over the data's value range, left to right:

* the histogram of the data, log counts (``log(1 + n)``, scaled to the panel height), dark
  gray;
* for compositing, the current classification's opacity by value, drawn as a white
  curve filled below with the base color at each value: a region-boundary
  classification's tissue ramp (the bracket of eq. 2.4: tissue opacities interpolated
  by value, 0 outside the first and last tissue, i.e. the opacity at full gradient
  strength), a transfer function's scalar opacity, and an isovalue surface as a spike
  of its opacity at its value (its width depends on the gradient, eq. 2.2); a strip of
  the base colors by value along the bottom;
* for the projection blend modes (MIP, MinIP, average), the gray the window maps each
  value to (``(f - (L - W/2)) / W`` clipped to [0, 1]) as a curve and a gray color bar
  along the bottom, with the window's two ends labelled in data units.

Everything moves with the two knobs: the panel draws ``preset.classification_for(level,
width)``, the classification the renderer uses.  One update (curve, fill, upload) costs
well under 5 ms at 600 x 100 pixels; the histogram is computed once per volume.
"""

from __future__ import annotations

import numpy as np

from volrend.scene import IsovalueContours, RegionBoundaries

#: most samples the histogram reads (an even stride through the data beyond that)
HISTOGRAM_SAMPLES = 2_000_000
#: rows of the color strip along the bottom of the panel
STRIP_ROWS = 8
HISTOGRAM_GRAY = 0.28
FILL_ALPHA = 0.55


def value_histogram(data, bins: int, value_range, max_samples: int = HISTOGRAM_SAMPLES):
    """Counts of the data values in ``bins`` equal bins over ``value_range``.

    Parameters
    ----------
    data : ndarray
        The volume's values (any shape).
    bins : int
        Number of bins (the panel's width in pixels: one bin per column).
    value_range : (low, high)
        Data units; values outside are not counted, ``high`` is in the last bin.
    max_samples : int
        Above this many values an even stride through the flattened data is counted.

    Returns
    -------
    counts : (bins,) int64
    edges : (bins + 1,) float64
    """
    flat = np.asarray(data).ravel()
    if flat.size > max_samples:
        flat = flat[:: -(-flat.size // max_samples)]
    low, high = float(value_range[0]), float(value_range[1])
    if not high > low:
        high = low + 1.0
    counts, edges = np.histogram(flat, bins=int(bins), range=(low, high))
    return counts.astype(np.int64), edges


def log_heights(counts) -> np.ndarray:
    """``log(1 + n) / log(1 + max n)`` per bin, float64 in [0, 1] (0 where all bins are empty)."""
    logs = np.log1p(np.asarray(counts, dtype=np.float64))
    top = logs.max() if logs.size else 0.0
    return logs / top if top > 0 else logs


def column_values(value_range, columns: int) -> np.ndarray:
    """The data value at the centre of each panel column, (columns,) float64."""
    low, high = float(value_range[0]), float(value_range[1])
    return low + (np.arange(columns) + 0.5) * (high - low) / columns


def value_to_column(value, value_range, columns: int) -> float:
    """Continuous panel column (0 at the left edge, ``columns`` at the right) of a data value."""
    low, high = float(value_range[0]), float(value_range[1])
    return (float(value) - low) * columns / (high - low)


def column_to_value(column: float, value_range, columns: int) -> float:
    """The data value at a continuous panel column (the inverse of :func:`value_to_column`)."""
    low, high = float(value_range[0]), float(value_range[1])
    return low + float(column) * (high - low) / columns


def opacity_profile(classification, values) -> tuple:
    """Opacity and base color by data value alone, for drawing.

    Parameters
    ----------
    classification : RegionBoundaries, IsovalueContours or TransferFunction
        Already moved to the current window.
    values : (n,) float64
        Data values, increasing and evenly spaced (the panel's columns).

    Returns
    -------
    opacity : (n,) float64 in [0, 1]
        Region boundaries: the tissue ramp of eq. 2.4 (the opacity where the gradient is at
        full strength), 0 outside the tissue values; a transfer function: its scalar
        opacity; isovalue contours: each surface's opacity in the column holding its value
        (eq. 2.2 at the isovalue), 0 elsewhere.
    colors : (n, 3) float64 in [0, 1]
        Base color by value, interpolated between the color stops as the renderer does.
    """
    values = np.asarray(values, dtype=np.float64)
    if hasattr(classification, "scalar_opacity"):  # TransferFunction
        return np.clip(classification.scalar_opacity(values), 0.0, 1.0), classification.base_colors(values)
    stops = classification.color_stops
    stop_values = np.array([s.value for s in stops])
    stop_colors = np.array([s.color for s in stops], dtype=np.float64)
    colors = np.stack([np.interp(values, stop_values, stop_colors[:, c]) for c in range(3)], axis=1)
    if isinstance(classification, RegionBoundaries):
        tissue_values = np.array([t.value for t in classification.tissues])
        opacity = np.interp(values, tissue_values, [t.opacity for t in classification.tissues])  # eq. 2.4's bracket
        opacity[(values < tissue_values[0]) | (values > tissue_values[-1])] = 0.0
        return opacity, colors
    if isinstance(classification, IsovalueContours):
        opacity = np.zeros(values.shape)
        if values.size:
            step = (values[-1] - values[0]) / max(values.size - 1, 1) if values.size > 1 else 1.0
            for surface in classification.surfaces:
                column = int(np.floor((surface.value - values[0]) / step + 0.5)) if step > 0 else 0
                if 0 <= column < values.size:
                    opacity[column] = max(opacity[column], surface.opacity)
        return opacity, colors
    raise TypeError(f"unknown classification {type(classification).__name__}")


def window_gray_profile(values, level: float, width: float) -> np.ndarray:
    """The gray a projection shows for each value: ``(f - (L - W/2)) / W`` clipped to [0, 1]."""
    from volrend.rays.projection import window_gray

    return window_gray(np.asarray(values, dtype=np.float64), (level, width)).astype(np.float64)


def histogram_layer(heights, rows: int) -> np.ndarray:
    """The histogram as bars: (rows, columns) float32 coverage, row 0 at the top."""
    heights = np.asarray(heights, dtype=np.float64)
    area = rows - STRIP_ROWS
    from_bottom = np.arange(area)[::-1]  # row r of the area is from_bottom[r] rows above the strip
    bars = (from_bottom[:, None] < np.rint(heights[None, :] * area)).astype(np.float32)
    return np.concatenate([bars, np.zeros((STRIP_ROWS, heights.size), np.float32)])


def curve_rows(profile, rows: int) -> np.ndarray:
    """Row (from the top) of the curve in each column for a profile in [0, 1], int64."""
    area = rows - STRIP_ROWS
    return (area - 1 - np.rint(np.clip(profile, 0.0, 1.0) * (area - 1))).astype(np.int64)


def compose_panel(histogram, profile, colors, strip_colors) -> np.ndarray:
    """The panel image: histogram, fill under the profile, curve, bottom strip.

    Each pixel is one of six kinds (background, histogram bar, fill, fill over a bar,
    curve, strip) looked up in a per-column palette: one gather, no per-pixel blending.

    Parameters
    ----------
    histogram : (rows, columns) float32
        :func:`histogram_layer` (bar coverage, 0 or 1).
    profile : (columns,) float64 in [0, 1]
        Opacity (compositing) or gray (projections) per column.
    colors : (columns, 3) float64
        Fill color per column.
    strip_colors : (columns, 3) float64
        The bottom strip's color per column.

    Returns
    -------
    (rows, columns, 3) uint8, row 0 at the top.
    """
    rows, columns = histogram.shape
    area = rows - STRIP_ROWS
    profile = np.asarray(profile, dtype=np.float64)
    tops = curve_rows(profile, rows)
    row = np.arange(area)[:, None]
    bars = histogram[:area] > 0
    kind = bars.astype(np.uint8)  # 0 background, 1 bar
    filled = (row >= tops[None, :]) & (profile[None, :] > 0)
    kind += np.uint8(2) * filled.astype(np.uint8)  # 2 fill, 3 fill over a bar
    # the curve: each column's top, joined to its left neighbour's so steep ramps stay connected
    left = np.concatenate([tops[:1], tops[:-1]])
    kind[(row >= np.minimum(tops, left)[None, :]) & (row <= np.maximum(tops, left)[None, :])] = 4
    fill = FILL_ALPHA * np.asarray(colors, dtype=np.float64)
    palette = np.stack([np.zeros((columns, 3)), np.full((columns, 3), HISTOGRAM_GRAY), fill,
                        fill + (1.0 - FILL_ALPHA) * HISTOGRAM_GRAY, np.ones((columns, 3)),
                        np.asarray(strip_colors, dtype=np.float64)])
    palette = np.clip(np.rint(palette * 255.0), 0, 255).astype(np.uint8)
    image = np.empty((rows, columns, 3), np.uint8)
    image[:area] = palette[kind, np.arange(columns)[None, :]]
    image[area:] = palette[5][None]
    return image


class PanelContent:
    """What the panel shows for a volume, a classification and a window (no VTK).

    Parameters
    ----------
    volume : Volume
    size : (columns, rows)
        The panel image in pixels.

    Attributes
    ----------
    value_range : (low, high)
        The data range the panel spans (data units), left edge to right edge.
    counts : (columns,) int64
        The histogram, one bin per column.
    """

    def __init__(self, volume, size=(512, 96)):
        self.volume = volume
        self.columns, self.rows = max(int(size[0]), 2), max(int(size[1]), STRIP_ROWS + 2)
        low, high = volume.value_range
        self.value_range = (low, high if high > low else low + 1.0)
        self.values = column_values(self.value_range, self.columns)
        self.counts, self.edges = value_histogram(volume.data, self.columns, self.value_range)
        self.histogram = histogram_layer(log_heights(self.counts), self.rows)

    def image(self, classification, level: float, width: float, blend: str = "composite") -> np.ndarray:
        """The panel for the current state, (rows, columns, 3) uint8, row 0 at the top.

        ``classification`` is the one already moved to ``(level, width)``; ``blend``
        other than ``"composite"`` draws the projection's gray window instead.
        """
        if blend == "composite":
            profile, colors = opacity_profile(classification, self.values)
            return compose_panel(self.histogram, profile, colors, colors)
        gray = window_gray_profile(self.values, level, width)
        shades = np.repeat(gray[:, None], 3, axis=1)
        return compose_panel(self.histogram, gray, np.full_like(shades, 0.6), shades)

    def window_columns(self, level: float, width: float) -> tuple:
        """Continuous columns of the window's two ends ``L - W/2`` and ``L + W/2``."""
        return (value_to_column(level - 0.5 * width, self.value_range, self.columns),
                value_to_column(level + 0.5 * width, self.value_range, self.columns))


def format_value(value: float, units: str) -> str:
    """A label in data units, e.g. ``"-160 HU"`` (three significant digits below 100)."""
    text = f"{value:.0f}" if abs(value) >= 100 else f"{value:.3g}"
    return f"{text} {units}".strip()


class TransferFunctionPanel:
    """The panel in a viewport of its own in the viewer's window.

    Parameters
    ----------
    render_window : vtkRenderWindow
    controller : ViewerController
        Read on every :meth:`update`: volume, preset, level, width, blend.

    Attributes
    ----------
    renderer : vtkRenderer
        The panel's viewport (on the window's top layer, not interactive).
    last_update_ms : float
        What the last redraw took (classification, image, upload).
    """

    def __init__(self, render_window, controller):
        import vtk

        self.window = render_window
        self.c = controller
        self.renderer = vtk.vtkRenderer()
        self.renderer.SetLayer(0)  # the bottom layer clears its viewport (upper layers draw over)
        self.renderer.InteractiveOff()
        self.renderer.SetBackground(0.05, 0.05, 0.07)
        self.texture = vtk.vtkImageData()
        self.actor = vtk.vtkImageActor()
        self.actor.GetMapper().SetInputData(self.texture)
        self.actor.InterpolateOff()
        self.renderer.AddActor(self.actor)
        self.renderer.GetActiveCamera().ParallelProjectionOn()
        self.labels = {}
        for name, justify in (("low", "left"), ("high", "right"), ("window_low", "centered"),
                              ("window_high", "centered"), ("title", "left")):
            text = vtk.vtkTextActor()
            prop = text.GetTextProperty()
            prop.SetFontSize(12)
            prop.SetColor(0.95, 0.95, 0.6 if name.startswith("window") else 0.95)
            getattr(prop, f"SetJustificationTo{justify.capitalize()}")()
            prop.SetVerticalJustificationToTop()
            text.GetPositionCoordinate().SetCoordinateSystemToNormalizedViewport()
            self.renderer.AddViewProp(text)
            self.labels[name] = text
        self.content = None
        self._state = None
        self.visible = False
        self.last_update_ms = 0.0
        self.renderer.SetDraw(False)

    def show(self, viewport=None):
        """Show the panel in ``viewport`` (normalized), or hide it (None)."""
        self.visible = viewport is not None
        if self.visible:
            self.renderer.SetViewport(*viewport)
            if not self.window.HasRenderer(self.renderer):
                self.window.AddRenderer(self.renderer)
        self.renderer.SetDraw(self.visible)
        self._state = None

    def update(self):
        """Redraw if the volume, classification, window, blend or panel size changed."""
        import time

        if not self.visible:
            return False
        width, height = (int(v) for v in self.renderer.GetSize())
        if width < 2 or height < STRIP_ROWS + 2:
            return False
        c = self.c
        state = (id(c.volume), c.preset.name, c.level, c.width, c.blend, width, height)
        if state == self._state:
            return False
        start = time.perf_counter()
        self._state = state
        if self.content is None or self.content.volume is not c.volume or (
                self.content.columns, self.content.rows) != (width, height):
            self.content = PanelContent(c.volume, (width, height))
        classification = c.preset.classification_for(c.level, c.width)
        self._upload(self.content.image(classification, c.level, c.width, c.blend))
        self._place_labels()
        self.last_update_ms = 1e3 * (time.perf_counter() - start)
        return True

    def _upload(self, rgb):
        from vtkmodules.util.numpy_support import numpy_to_vtk

        rows, columns = rgb.shape[:2]
        flat = np.ascontiguousarray(rgb[::-1]).reshape(-1, 3)  # VTK images start at the bottom row
        array = numpy_to_vtk(flat, deep=True)
        array.SetName("panel")
        self.texture.SetDimensions(columns, rows, 1)
        self.texture.GetPointData().SetScalars(array)
        self.texture.Modified()
        camera = self.renderer.GetActiveCamera()
        camera.SetFocalPoint((columns - 1) / 2.0, (rows - 1) / 2.0, 0.0)
        camera.SetPosition((columns - 1) / 2.0, (rows - 1) / 2.0, 1.0)
        camera.SetViewUp(0, 1, 0)
        camera.SetParallelScale(rows / 2.0)
        self.renderer.ResetCameraClippingRange()

    def _place_labels(self):
        c, content = self.c, self.content
        units = c.volume.units
        low, high = content.value_range
        above_strip = (STRIP_ROWS + 14.0) / content.rows  # the value axis' ends, just above the color strip
        self.labels["low"].SetInput(format_value(low, units))
        self.labels["low"].SetPosition(0.005, above_strip)
        self.labels["high"].SetInput(format_value(high, units))
        self.labels["high"].SetPosition(0.995, above_strip)
        projection = c.blend != "composite"
        title = (f"{c.blend.upper() if c.blend != 'average' else 'AVG'} window" if projection
                 else f"{c.preset.name}: opacity")
        self.labels["title"].SetInput(f"{title}   L {format_value(c.level, units)}   W {format_value(c.width, units)}")
        self.labels["title"].SetPosition(0.005, 0.97)
        ends = content.window_columns(c.level, c.width)
        for name, value, column in (("window_low", c.level - 0.5 * c.width, ends[0]),
                                    ("window_high", c.level + 0.5 * c.width, ends[1])):
            label = self.labels[name]
            label.SetVisibility(projection and 0 <= column <= content.columns)
            label.SetInput(format_value(value, units))
            label.SetPosition(float(np.clip(column / content.columns, 0.04, 0.96)), 0.62)
