"""``volrend view``: the interactive reading station of thesis ch. 6 (PyVista, no Qt).

The window shows volrend's image (on a background layer) for the plotter's camera,
which the mouse moves as in any VTK window.  Controls:

* left drag: rotate; shift/middle drag: pan; wheel/right drag: zoom; ``r``: reset view;
* **Ctrl + left drag**: the two-knob window — horizontal moves the level, vertical
  the width (as radiology viewers); the two sliders show and set them in data units;
* the box widget: region of interest; ``i`` scales inside/outside it, ``[`` / ``]``
  lower/raise its opacity scale, ``b`` turns it on/off, ``c`` caps the cut;
* the yellow sphere: the light's direction (drag it around the volume);
* ``o``: orthographic/perspective; ``n``: next preset; ``m``: next blend mode (composite, MIP, MinIP, average); ``k``: save a screenshot;
  ``h``: show/hide this help.

While the user drags, each event gets one cheap adaptively sampled frame (ch. 4);
when they stop, a timer refines the picture one frame per tick, and a new event
abandons the refinement at once (no tick blocks longer than one frame).  All state
and every decision about what to recompute is in :class:`ViewerController`; this
module only forwards events.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np

from volrend_app.controller import ViewerController

os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow" if not os.environ.get("DISPLAY")
                      else "vtkXOpenGLRenderWindow")

HELP = ("drag: rotate   Ctrl+drag: level (x) / width (y)\n"
        "box: region   i: in/out   [ ]: scale   b: on/off   c: cap\n"
        "sphere: light   o: ortho/persp   n: next preset   m: blend mode\n"
        "r: reset view   k: screenshot   h: hide help")
HELP += "\nl: slices   t: histogram panel (click: level)   click: crosshair   wheel: next slice"


class Viewer:
    """A PyVista window around a :class:`ViewerController`.

    Parameters
    ----------
    controller : ViewerController
    off_screen : bool
        Render without a window (tests, screenshots).
    widgets : bool
        Show sliders, box and light widgets, text.
    """

    def __init__(self, controller: ViewerController, off_screen: bool = False, widgets: bool = True):
        import pyvista as pv
        import vtk
        from vtkmodules.util.numpy_support import numpy_to_vtk

        self.c = controller
        self._numpy_to_vtk = numpy_to_vtk
        w, h = controller.size
        self.plotter = pv.Plotter(off_screen=off_screen, window_size=(w, h))
        p = self.plotter
        p.set_background("black")
        vol = controller.volume
        corners = vol.bounds_corners()
        self.center = corners.mean(axis=0)
        self.radius = 0.5 * vol.diagonal
        # the volume's cell box as an outline: orientation for the user, bounds for the camera
        edges = [(0, 1), (2, 3), (4, 5), (6, 7), (0, 2), (1, 3), (4, 6), (5, 7), (0, 4), (1, 5), (2, 6), (3, 7)]
        lines = np.hstack([[2, a, b] for a, b in edges])
        self.outline = p.add_mesh(pv.PolyData(corners, lines=lines), color="gray", opacity=0.35, name="outline")
        # background layer: volrend's image, drawn pixel for pixel behind the 3-D layer
        self.bg = vtk.vtkRenderer()
        self.bg.SetLayer(0)
        self.bg.InteractiveOff()
        p.ren_win.SetNumberOfLayers(2)
        p.renderer.SetLayer(1)
        p.ren_win.AddRenderer(self.bg)
        self.image = vtk.vtkImageData()
        self.image_actor = vtk.vtkImageActor()
        self.image_actor.GetMapper().SetInputData(self.image)
        self.image_actor.InterpolateOff()  # one image pixel per screen pixel, unfiltered
        self.bg.AddActor(self.image_actor)
        self.bg.GetActiveCamera().ParallelProjectionOn()
        controller.camera.to_vtk(p.camera)
        self._dirty = True
        self._in_update = False
        self._window_drag = None
        self.frames_shown = 0
        self.screenshot_dir = Path(".")
        self.widgets = widgets
        self._help_visible = True
        self.on_done = None
        p.ren_win.AddObserver("StartEvent", self._before_render)
        if widgets:
            self._add_widgets()
            # PyVista calls the box callback once on creation: keep the region off until
            # the user moves the box (or presses b)
            controller.roi_enabled = False
        from volrend_app.viewer_layout import ReadingLayout

        self.layout = ReadingLayout(self)  # the slices and the transfer-function panel (l, t)
        self._add_keys()
        self._install_window_drag()
        self._show(controller.interactive_frame())

    # ------------------------------------------------------------------ widgets
    def _add_widgets(self):
        p, c, vol = self.plotter, self.c, self.c.volume
        lo, hi = vol.value_range
        span = max(hi - lo, 1e-6)
        units = f" ({vol.units})" if vol.units else ""
        self.level_slider = p.add_slider_widget(
            lambda v: self.on_level(v), rng=[lo - 0.5 * span, hi + 0.5 * span], value=c.level,
            title=f"level{units}", pointa=(0.62, 0.86), pointb=(0.97, 0.86), style="modern",
            interaction_event="always", fmt="%.0f")
        self.width_slider = p.add_slider_widget(
            lambda v: self.on_width(v), rng=[span / 500.0, 2 * span], value=c.width,
            title=f"width{units}", pointa=(0.62, 0.72), pointb=(0.97, 0.72), style="modern",
            interaction_event="always", fmt="%.0f")
        corners = vol.bounds_corners()
        lo_c, hi_c = corners.min(axis=0), corners.max(axis=0)
        quarter = 0.25 * (hi_c - lo_c)
        start = np.ravel(np.column_stack([self.center - quarter, self.center + quarter]))
        self.box_widget = p.add_box_widget(lambda box: self.on_box(box.bounds), bounds=start,
                                           rotation_enabled=False, color="cyan", interaction_event="end")
        light = self.center + 1.2 * self.radius * self.c.light_direction()
        self.light_widget = p.add_sphere_widget(lambda center: self.on_light(center), center=light,
                                                radius=0.06 * self.radius, color="yellow",
                                                interaction_event="end")
        modality = vol.modality.upper()
        if modality in ("CT", "MR", "PT", "NM", "US"):  # patient LPS world: label the axes L, P, S
            p.add_axes(xlabel="L", ylabel="P", zlabel="S", viewport=(0.85, 0.0, 1.0, 0.15))
        else:
            p.add_axes(viewport=(0.85, 0.0, 1.0, 0.15))
        self.frame_slider = None
        if c.series is not None and len(c.series) > 1:  # 4-D input: a time slider steps through the frames
            self.frame_slider = p.add_slider_widget(
                lambda v: self.on_frame(v), rng=[0, len(c.series) - 1], value=c.frame_index,
                title=f"frame ({c.series.axis})", pointa=(0.62, 0.58), pointb=(0.97, 0.58), style="modern",
                interaction_event="end", fmt="%.0f")
        self._help_actor = p.add_text(HELP, position=(6, 6), font_size=5, color="white", name="help")
        self._update_status()

    def _update_status(self):
        if not self.widgets:
            return
        self.plotter.add_text(self.c.status_line(), position="upper_left", font_size=8, color="white",
                              name="status")
        labels = self.c.orientation_labels()
        if labels is not None:
            for edge, key in (("left_edge", "left"), ("right_edge", "right"), ("upper_edge", "top"),
                              ("lower_edge", "bottom")):
                self.plotter.add_text(labels[key], position=edge, font_size=10, color="yellow",
                                      name=f"orient_{key}")

    def _add_keys(self):
        p, c = self.plotter, self.c
        bindings = {
            "i": lambda: self._event(c.toggle_roi_inside),
            "bracketleft": lambda: self._event(lambda: c.set_roi_scale(max(0.0, round(c.roi_scale - 0.1, 3)))),
            "bracketright": lambda: self._event(lambda: c.set_roi_scale(round(c.roi_scale + 0.1, 3))),
            "b": lambda: self._event(lambda: c.enable_roi(not c.roi_enabled)),
            "c": lambda: self._event(c.toggle_roi_cap),
            "o": self.toggle_projection,
            "n": self.next_preset,
            "m": lambda: self._event(self.c.cycle_blend),
            "k": lambda: self.save_screenshot(),
            "h": self.toggle_help,
            "l": self.layout.toggle_slices,
            "t": self.layout.toggle_panel,
        }
        for key, fn in bindings.items():
            p.clear_events_for_key(key, raise_on_missing=False)
            p.add_key_event(key, fn)

    def _install_window_drag(self):
        """Ctrl + left drag moves the window level (x) and width (y)."""
        style = self.plotter.iren.style
        iren = self.plotter.iren.interactor
        style.RemoveObservers("LeftButtonPressEvent")
        style.RemoveObservers("LeftButtonReleaseEvent")

        def press(obj, _event):
            if iren.GetControlKey():
                self._window_drag = iren.GetEventPosition()
            else:
                style._press()

        def move(obj, _event):
            if self._window_drag is not None:
                x, y = iren.GetEventPosition()
                x0, y0 = self._window_drag
                self._window_drag = (x, y)
                self.on_window_drag(x - x0, y - y0)
            else:
                style.OnMouseMove()

        def release(obj, _event):
            if self._window_drag is not None:
                self._window_drag = None
            else:
                style._release()

        style.AddObserver("LeftButtonPressEvent", press)
        style.AddObserver("MouseMoveEvent", move)
        style.AddObserver("LeftButtonReleaseEvent", release)

    # ------------------------------------------------------------------ events
    def _event(self, action):
        action()
        self._dirty = True
        self.render()

    def on_frame(self, value):
        """The time slider: show the nearest frame of the 4-D series."""
        k = int(round(value))
        if k != self.c.frame_index:
            self._event(lambda: self.c.set_frame(k))

    def on_level(self, value):
        self._event(lambda: self.c.set_window(level=value))

    def on_width(self, value):
        self._event(lambda: self.c.set_window(width=value))

    def on_window_drag(self, dx, dy):
        self._event(lambda: self.c.drag_window(dx, dy))
        if self.widgets:
            self.level_slider.GetRepresentation().SetValue(self.c.level)
            self.width_slider.GetRepresentation().SetValue(self.c.width)

    def on_box(self, bounds):
        b = np.asarray(bounds, dtype=np.float64)
        self._event(lambda: self.c.set_roi_box(b[0::2], b[1::2]))

    def on_light(self, center):
        d = np.asarray(center, dtype=np.float64) - self.center
        if np.linalg.norm(d) > 0:
            self._event(lambda: self.c.set_light_direction(d / np.linalg.norm(d)))

    def toggle_projection(self):
        self.c.toggle_projection()
        self.c.camera.to_vtk(self.plotter.camera)
        self._dirty = True
        self.render()

    def next_preset(self):
        """``n``: the next preset whose modality fits the volume (the controller decides)."""
        self._event(self.c.next_preset)

    def toggle_help(self):
        self._help_visible = not self._help_visible
        if self.widgets:
            self._help_actor.SetVisibility(self._help_visible)
        self.render()

    def _camera_changed(self) -> bool:
        """Compare the window's camera with the controller's; adopt it if it moved."""
        from volrend.camera import Camera

        cam = Camera.from_vtk(self.plotter.camera)
        if cam != self.c.camera:
            self.c.set_camera(cam)
            return True
        return False

    # ------------------------------------------------------------------ frames
    def _before_render(self, *_):
        """Before every window render: a new cheap frame if anything changed."""
        if self._in_update:
            return
        size = tuple(int(v) for v in self.plotter.renderer.GetSize())  # the 3-D view's viewport
        if size != self.c.size and min(size) > 0:
            self.c.set_size(*size)
            self._dirty = True
        if self._camera_changed():
            self._dirty = True
        if not self._dirty:
            return
        self._dirty = False
        self._show(self.c.interactive_frame())

    def _show(self, img):
        """Put a frame on the background layer (rows flipped: VTK images start at the bottom)."""
        h, w = img.rgba.shape[:2]
        rgb = np.ascontiguousarray(img.to_uint8()[::-1]).reshape(-1, 3)
        self.image.SetDimensions(w, h, 1)
        arr = self._numpy_to_vtk(rgb, deep=True)
        arr.SetName("rgb")
        self.image.GetPointData().SetScalars(arr)
        self.image.Modified()
        cam = self.bg.GetActiveCamera()
        cam.SetFocalPoint((w - 1) / 2.0, (h - 1) / 2.0, 0.0)
        cam.SetPosition((w - 1) / 2.0, (h - 1) / 2.0, 1.0)
        cam.SetViewUp(0, 1, 0)
        cam.SetParallelScale(h / 2.0)
        self.bg.ResetCameraClippingRange()
        self.frames_shown += 1
        self._update_status()

    def render(self):
        """Render the window now (PyVista's ``render`` waits for ``show``; this does not)."""
        self.plotter.ren_win.Render()

    def tick(self):
        """One timer tick: the next refinement frame, if any (at most one frame of work)."""
        if self._dirty or self._camera_changed():
            self._dirty = True
            self.render()
            return True
        img = self.c.refine_step(cancel=lambda: self._dirty)
        if img is None:
            if self.on_done is not None and not self.c.refining:
                done, self.on_done = self.on_done, None
                done()
            return False
        self._show(img)
        self._in_update = True
        try:
            self.render()
        finally:
            self._in_update = False
        return True

    def refine_all(self):
        """Refine to the full image now (tests, screenshots)."""
        while self.tick():
            pass

    def save_screenshot(self, path=None):
        """Save the window as PNG (default ``volrend_<time>.png``), atomically; returns the path."""
        from volrend.output import atomic_path

        path = Path(path) if path else self.screenshot_dir / time.strftime("volrend_%Y%m%d_%H%M%S.png")
        with atomic_path(path) as tmp:
            self.plotter.screenshot(str(tmp), return_img=False)
        return path

    def show(self, tick_ms: int = 30):
        """Open the window and run the event loop until it is closed."""
        iren = self.plotter.iren
        self.plotter.show(interactive_update=True, auto_close=False)
        iren.add_observer("TimerEvent", lambda *_: self.tick())
        iren.interactor.CreateRepeatingTimer(int(tick_ms))
        iren.interactor.Start()
        self.plotter.close()


def run(args) -> int:
    """``volrend view INPUT``: open the viewer (or, with --screenshot, save one and exit)."""
    from volrend_app.inputs import CLIError

    if not args.offscreen and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        raise CLIError("volrend view needs a display (DISPLAY is not set); run it under X11 or xvfb-run, "
                       "or use --offscreen --screenshot PATH")
    if args.offscreen and not args.screenshot:
        raise CLIError("--offscreen needs --screenshot PATH (an off-screen window cannot be looked at)")
    if args.preset and args.preset_file:
        raise CLIError("give either --preset NAME or --preset-file FILE, not both")
    preset = args.preset
    if args.preset_file:
        from volrend.preset_files import resolve_preset

        preset = resolve_preset(file=args.preset_file)
    from volrend_app.inputs import load_input_series

    series, _ = load_input_series(args)
    volume = series.frame(args.frame or 0)
    controller = ViewerController(volume, preset=preset, size=args.size, series=series)
    if args.level is not None or args.width is not None:
        controller.set_window(args.level, args.width)
    viewer = Viewer(controller, off_screen=bool(args.offscreen))
    if args.screenshot:
        out = Path(args.screenshot)

        def finish():
            viewer.save_screenshot(out)
            viewer.plotter.iren.interactor.TerminateApp()

        if args.offscreen:
            viewer.refine_all()
            viewer.save_screenshot(out)
            viewer.plotter.close()
            return 0
        viewer.on_done = finish
    viewer.show()
    return 0
