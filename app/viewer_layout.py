"""Where the viewer's viewports sit in the window: the 3-D view, the slices, the panel.

Two layouts, toggled by the viewer's ``l`` key:

* **3-D only**: the 3-D view fills the window;
* **3-D + slices** (a radiology reading station): the axial, coronal and sagittal
  slices in a column on the left, one third of the window wide, the 3-D view (big) to
  their right.

The transfer-function panel (``t``), when shown, is a strip along the bottom under the
3-D view.  Viewports are VTK's normalized ``(x0, y0, x1, y1)``, snapped to whole pixels
so that the 3-D view's image (volrend's frame) maps one pixel to one pixel.
"""

from __future__ import annotations

from volrend_app.viewer_panel import TransferFunctionPanel, column_to_value
from volrend_app.viewer_slices import SliceViews, pick_point

#: the slice column's share of the window width
SLICE_COLUMN = 1.0 / 3.0
#: the panel strip's height: this share of the window height, at least ``PANEL_MIN_PIXELS``
PANEL_SHARE = 0.2
PANEL_MIN_PIXELS = 72
#: the slices, top to bottom, in the column
SLICE_ORDER = ("axial", "coronal", "sagittal")


def layout_viewports(window_size, slices: bool, panel: bool) -> dict:
    """Normalized viewports of every shown view.

    Parameters
    ----------
    window_size : (width, height)
        The window in pixels.
    slices : bool
        Show the three slices (the reading layout).
    panel : bool
        Show the transfer-function panel.

    Returns
    -------
    dict
        ``"3d"`` → ``(x0, y0, x1, y1)``, and where shown ``"panel"`` and
        ``"axial"``, ``"coronal"``, ``"sagittal"``; each corner a multiple of one pixel
        (``x / width``, ``y / height``).  Shown views never overlap and together cover
        the window.
    """
    width, height = (max(int(v), 1) for v in window_size)
    column = int(round(SLICE_COLUMN * width)) if slices and width >= 3 else 0
    strip = 0
    if panel:
        strip = min(max(PANEL_MIN_PIXELS, int(round(PANEL_SHARE * height))), height // 2)
    ports = {"3d": (column / width, strip / height, 1.0, 1.0)}
    if panel:
        ports["panel"] = (column / width, 0.0, 1.0, strip / height)
    if slices:
        cuts = [int(round(height * k / len(SLICE_ORDER))) for k in range(len(SLICE_ORDER) + 1)]
        for row, name in enumerate(SLICE_ORDER):  # axial on top
            top, bottom = height - cuts[row], height - cuts[row + 1]
            ports[name] = (0.0, bottom / height, column / width, top / height)
    return ports


def viewport_pixels(viewport, window_size) -> tuple:
    """The pixel rectangle ``(x0, y0, width, height)`` of a normalized viewport (y up)."""
    width, height = (int(v) for v in window_size)
    x0, y0 = int(round(viewport[0] * width)), int(round(viewport[1] * height))
    x1, y1 = int(round(viewport[2] * width)), int(round(viewport[3] * height))
    return x0, y0, x1 - x0, y1 - y0


def viewport_at(ports: dict, position, window_size):
    """The name of the viewport holding display pixel ``position`` ((x, y), y up), or None."""
    x, y = position
    for name, port in ports.items():
        x0, y0, w, h = viewport_pixels(port, window_size)
        if x0 <= x < x0 + w and y0 <= y < y0 + h:
            return name
    return None


class ReadingLayout:
    """The viewer's layouts, the transfer-function panel and the slices, and their events.

    Built by :class:`~volrend_app.viewer.Viewer` once; it shrinks the 3-D view (the
    plotter's renderer and the background layer with volrend's image) to its viewport,
    redraws the panel and the slices before each window render when the state they show
    changed, and takes the mouse events that fall in the slices (click/drag: move the
    crosshair, wheel: step through the planes; Ctrl + drag still sets the window there), in
    the panel (click/drag: the level to the value under the cursor) and a click without
    drag in the 3-D view (the crosshair to the first visible sample).

    Parameters
    ----------
    viewer : Viewer
    """

    #: observer priority: above the widgets (0.5) and the interactor style (0)
    PRIORITY = 2.0
    #: a press and release this close (pixels) is a click, not a drag
    CLICK_PIXELS = 2

    def __init__(self, viewer):
        self.viewer = viewer
        plotter = viewer.plotter
        self.window = plotter.ren_win
        self.panel = TransferFunctionPanel(self.window, viewer.c)
        self.slices = SliceViews(self.window, plotter.renderer, viewer.c)
        self.show_slices = False
        self.show_panel = False
        self.ports = layout_viewports(self._window_size(), False, False)
        self._applied_size = None
        self._slice_drag = None
        self._panel_drag = False
        self._click = None
        self._slider_positions = {}
        self._overlay = None
        self.window.AddObserver("StartEvent", lambda *_: self.before_render(), self.PRIORITY)
        interactor = plotter.iren.interactor
        for event, handler in (("LeftButtonPressEvent", self._press), ("MouseMoveEvent", self._move),
                               ("LeftButtonReleaseEvent", self._release),
                               ("MouseWheelForwardEvent", lambda i, e: self._wheel(i, e, 1)),
                               ("MouseWheelBackwardEvent", lambda i, e: self._wheel(i, e, -1))):
            tag = interactor.AddObserver(event, handler, self.PRIORITY)
            setattr(self, f"_tag_{event}", tag)
        # the interactor style grabs the mouse focus on a press in 3-D (to rotate): a passive
        # observer still hears the release that ends a click there
        tag = interactor.AddObserver("LeftButtonReleaseEvent", self._release_click, self.PRIORITY)
        interactor.GetCommand(tag).SetPassiveObserver(1)

    def _window_size(self) -> tuple:
        return tuple(int(v) for v in self.window.GetSize())

    # ------------------------------------------------------------------ keys
    def toggle_slices(self):
        """``l``: 3-D only ↔ 3-D + slices."""
        self.set_layout(slices=not self.show_slices)

    def toggle_panel(self):
        """``t``: the transfer-function panel on/off."""
        self.set_layout(panel=not self.show_panel)

    def set_layout(self, slices=None, panel=None):
        """Show or hide the slices and the panel (None keeps one), and render."""
        if slices is not None:
            self.show_slices = bool(slices)
        if panel is not None:
            self.show_panel = bool(panel)
        self._apply()
        self.viewer._dirty = True
        self.viewer.render()

    # ------------------------------------------------------------------ viewports
    def _apply(self):
        size = self._window_size()
        self._applied_size = size
        self.ports = layout_viewports(size, self.show_slices, self.show_panel)
        view = self.ports["3d"]
        self.viewer.plotter.renderer.SetViewport(*view)
        self.viewer.bg.SetViewport(*view)
        axes = getattr(self.viewer.plotter.renderer, "axes_widget", None)
        if axes is not None:  # the orientation axes sit in the 3-D view's bottom-right corner
            x0, y0, x1, y1 = view
            axes.SetViewport(x1 - 0.15 * (x1 - x0), y0, x1, y0 + 0.15 * (y1 - y0))
        self._fit_sliders(view)
        self.panel.show(self.ports.get("panel"))
        self.slices.show({name: self.ports[name] for name in SLICE_ORDER} if self.show_slices else None)

    def _fit_sliders(self, view):
        """Keep the sliders where they were relative to the 3-D view, and working.

        A 2-D widget in a renderer whose viewport is not the whole window is drawn from
        the viewport's origin but picked in window coordinates (VTK 9), so in the smaller
        3-D view the sliders move to a transparent whole-window overlay renderer (the top
        layer), at positions scaled into the 3-D view's rectangle.
        """
        registry = getattr(self.viewer.plotter, "widgets", None)
        sliders = list(getattr(registry, "slider_widgets", []))
        if not sliders:
            return
        if self._overlay is None:
            import vtk

            self._overlay = vtk.vtkRenderer()
            self._overlay.InteractiveOff()
            self.window.SetNumberOfLayers(max(self.window.GetNumberOfLayers(), 3))
            self._overlay.SetLayer(self.window.GetNumberOfLayers() - 1)
            self.window.AddRenderer(self._overlay)
        for widget in sliders:
            representation = widget.GetRepresentation()
            ends = (representation.GetPoint1Coordinate(), representation.GetPoint2Coordinate())
            if any(end.GetCoordinateSystemAsString() != "Normalized Display" for end in ends):
                continue
            full_window = self._slider_positions.setdefault(id(widget), tuple(end.GetValue() for end in ends))
            if widget.GetCurrentRenderer() is not self._overlay:
                enabled = widget.GetEnabled()
                widget.Off()
                widget.SetCurrentRenderer(self._overlay)
                widget.SetDefaultRenderer(self._overlay)
                representation.SetRenderer(self._overlay)
                widget.SetEnabled(enabled)
            for end, (x, y, z) in zip(ends, full_window):
                end.SetValue(view[0] + x * (view[2] - view[0]), view[1] + y * (view[3] - view[1]), z)
            representation.Modified()
            representation.BuildRepresentation()

    def before_render(self):
        """Before each window render: follow a resize, redraw the panel and the slices."""
        if (self.show_slices or self.show_panel) and self._window_size() != self._applied_size:
            self._apply()
        self.panel.update()
        self.slices.update()

    # ------------------------------------------------------------------ mouse
    def _abort(self, event):
        self.viewer.plotter.iren.interactor.GetCommand(getattr(self, f"_tag_{event}")).SetAbortFlag(1)

    def _where(self, interactor):
        return viewport_at(self.ports, interactor.GetEventPosition(), self._window_size())

    def _press(self, interactor, event):
        name = self._where(interactor)
        if name == "panel" and not interactor.GetControlKey():
            self._panel_drag = True
            self._level_at(interactor.GetEventPosition()[0])
            self._abort(event)
        elif not self.show_slices:
            return
        elif name in SLICE_ORDER and not interactor.GetControlKey():
            self._slice_drag = name
            self.slices.view_at(name, *interactor.GetEventPosition())
            self._abort(event)
            self.viewer.render()
        elif name == "3d":
            self._click = interactor.GetEventPosition()

    def _move(self, interactor, event):
        if self._panel_drag:
            self._level_at(interactor.GetEventPosition()[0])
            self._abort(event)
        elif self._slice_drag is not None:
            self.slices.view_at(self._slice_drag, *interactor.GetEventPosition())
            self._abort(event)
            self.viewer.render()

    def _release(self, interactor, event):
        if self._panel_drag or self._slice_drag is not None:
            self._panel_drag, self._slice_drag = False, None
            self._abort(event)

    def _level_at(self, x: int):
        """A click or drag in the panel: the window's level to the value under the cursor."""
        content = self.panel.content
        if content is None:
            return
        x0, _, width, _ = viewport_pixels(self.ports["panel"], self._window_size())
        level = column_to_value((x - x0 + 0.5) * content.columns / max(width, 1), content.value_range, content.columns)
        self.viewer.on_level(level)
        slider = getattr(self.viewer, "level_slider", None)
        if slider is not None:  # the slider shows the new level
            slider.GetRepresentation().SetValue(level)

    def _release_click(self, interactor, event):
        if self._click is None:
            return
        (x0, y0), (x, y) = self._click, interactor.GetEventPosition()
        self._click = None
        if max(abs(x - x0), abs(y - y0)) <= self.CLICK_PIXELS:
            self.pick(x, y)

    def _wheel(self, interactor, event, planes):
        if not self.show_slices:
            return
        name = self._where(interactor)
        if name in SLICE_ORDER:
            self.slices.step(name, planes)
            self._abort(event)
            self.viewer.render()

    def pick(self, x: int, y: int):
        """Put the crosshair on the first visible sample under display pixel (x, y) of the 3-D view.

        Returns the world point, or None where the ray meets nothing (the crosshair stays).
        """
        x0, y0, width, height = viewport_pixels(self.ports["3d"], self._window_size())
        c = self.viewer.c
        scene = c.scene()
        columns, rows = scene.image_size
        column, row = int(x - x0), int(rows - 1 - (y - y0))
        point = pick_point(c.renderer, scene, column, row)
        if point is not None:
            self.slices.set_point(point)
            self.viewer.render()
        return point
