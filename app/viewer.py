"""``volrend view``: the interactive reading station of thesis ch. 6 (PyVista, no Qt).

The window ("volrend — FILE") shows volrend's image (on a background layer) for the
plotter's camera, which the mouse moves as in any VTK window.  Controls:

* left drag: rotate; shift/middle drag: pan; wheel/right drag: zoom; ``r``: reset the
  view (the volume centred and framed, from the patient's front);
* **Ctrl + left drag**: the two-knob window, as ``vtkInteractorStyleImage`` and PACS
  viewers: horizontal changes the width (right widens), vertical the level (up raises
  it); a drag across the whole image changes a knob by about the current width.  The
  two sliders show and set them in data units and follow every change (drags,
  presets);
* ``b``: the region of interest on/off (the cyan box, shown only while it is on);
  ``i`` scales inside/outside it, ``[`` / ``]`` lower/raise its opacity scale, ``c``
  caps the cut;
* ``p``: the oblique clip plane on/off (a plane widget: drag the plane, tilt its
  normal, which points toward the half kept); the cut is capped;
* the yellow sphere: the light's direction (drag it around the volume);
* ``o``: orthographic/perspective; ``n``: next preset (of the volume's modality);
  ``m``: next blend mode (composite, MIP, MinIP, average, attenuated MIP); ``k``: save the volume
  image (no widgets) as PNG and print its path; ``h``: show/hide the help.

While the user drags, each event gets one cheap adaptively sampled frame (ch. 4);
when they stop, a timer refines the picture one frame per tick, and a new event
abandons the refinement at once (no tick blocks longer than one frame).  All state
and every decision about what to recompute is in :class:`ViewerController`; this
module only forwards events and lays out the window (texts in normalized viewport
coordinates; sliders and the axes re-laid-out as soon as the window is resized).
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np

from volrend_app.controller import ViewerController

os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow" if not os.environ.get("DISPLAY")
                      else "vtkXOpenGLRenderWindow")

HELP = ("drag: rotate    Ctrl+drag: width (x) / level (y)    r: reset view\n"
        "b: region on/off    i: in/out    [ ]: scale    c: cap\n"
        "p: clip plane    sphere: light    o: ortho/persp\n"
        "n: next preset    m: blend mode    k: save image    h: hide help")
HELP += "\nl: slices   t: histogram panel (click: level)   click: crosshair   wheel: next slice"

#: where things sit, normalized viewport coordinates (x, y) of a text's anchor
STATUS_AT = (0.01, 0.985)       # top left, two lines downward
STATUS_SEPARATOR = "  \u00b7  "
LETTERS_AT = {"top": (0.5, 0.86), "bottom": (0.5, 0.015), "left": (0.012, 0.5), "right": (0.988, 0.5)}
HELP_AT = (0.01, 0.07)          # bottom left, above the lower orientation letter
LEVEL_SLIDER = ((0.64, 0.84), (0.97, 0.84))
WIDTH_SLIDER = ((0.64, 0.66), (0.97, 0.66))
FRAME_SLIDER = ((0.64, 0.48), (0.97, 0.48))
AXES_VIEWPORT = (0.85, 0.0, 1.0, 0.15)


class Viewer:
    """A PyVista window around a :class:`ViewerController`.

    Parameters
    ----------
    controller : ViewerController
    off_screen : bool
        Render without a window (tests, screenshots).
    widgets : bool
        Show sliders, box, plane and light widgets, text.
    title : str, optional
        What the window title names after "volrend — " (default: the volume's name).
    """

    def __init__(self, controller: ViewerController, off_screen: bool = False, widgets: bool = True,
                 title: str | None = None):
        import pyvista as pv
        import vtk
        from vtkmodules.util.numpy_support import numpy_to_vtk

        self.c = controller
        self._vtk = vtk
        self._numpy_to_vtk = numpy_to_vtk
        w, h = controller.size
        self.title = f"volrend — {title or controller.volume.name or 'volume'}"
        self.plotter = pv.Plotter(off_screen=off_screen, window_size=(w, h), title=self.title)
        p = self.plotter
        p.ren_win.SetWindowName(self.title)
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
        self._laid_out_size = None
        self.frames_shown = 0
        self.screenshot_dir = Path(".")
        self.widgets = widgets
        self._help_visible = True
        self.on_done = None
        self.texts = {}
        self._font_points = {}
        p.ren_win.AddObserver("StartEvent", self._before_render)
        if widgets:
            self._add_widgets()
            controller.add_window_listener(self._sync_sliders)
            # a resize re-lays the widgets out at once, not at the next event
            p.ren_win.AddObserver("WindowResizeEvent", self._on_resize)
            p.ren_win.AddObserver("ModifiedEvent", self._on_resize)
        from volrend_app.viewer_layout import ReadingLayout

        self.layout = ReadingLayout(self)  # the slices and the transfer-function panel (l, t)
        self._add_keys()
        self._install_window_drag()
        self._show(controller.interactive_frame())

    # ------------------------------------------------------------------ widgets
    def _text(self, name, text, at, size, color="white", justify="left", vertical="bottom"):
        """A text actor anchored at normalized viewport coordinates ``at`` (it stays
        there whatever the window size)."""
        actor = self._vtk.vtkTextActor()
        actor.SetInput(text)
        actor.GetPositionCoordinate().SetCoordinateSystemToNormalizedViewport()
        actor.GetPositionCoordinate().SetValue(*at)
        prop = actor.GetTextProperty()
        prop.SetFontSize(self._font_size(size))
        prop.SetFontFamilyToArial()
        prop.SetColor(*{"white": (1, 1, 1), "yellow": (1, 1, 0)}[color])
        getattr(prop, f"SetJustificationTo{justify.capitalize()}")()
        getattr(prop, f"SetVerticalJustificationTo{vertical.capitalize()}")()
        self.plotter.renderer.AddViewProp(actor)
        self.texts[name] = actor
        self._font_points[name] = size
        return actor

    def _font_size(self, points: int) -> int:
        """``points`` at a 512-pixel window, scaled with the window (half to twice)."""
        w, h = self.plotter.ren_win.GetSize() if min(self.plotter.ren_win.GetSize()) > 0 else self.c.size
        return max(6, int(round(points * min(2.0, max(0.5, min(w, h) / 512.0)))))

    def _add_widgets(self):
        p, c, vol = self.plotter, self.c, self.c.volume
        lo, hi = vol.value_range
        span = max(hi - lo, 1e-6)
        units = f" ({vol.units})" if vol.units else ""
        self.level_slider = p.add_slider_widget(
            lambda v: self.on_level(v), rng=[lo - 0.5 * span, hi + 0.5 * span], value=c.level,
            title=f"level{units}", pointa=LEVEL_SLIDER[0], pointb=LEVEL_SLIDER[1], style="modern",
            interaction_event="always", fmt="%.0f")
        self.width_slider = p.add_slider_widget(
            lambda v: self.on_width(v), rng=[span / 1000.0, 2 * span], value=c.width,
            title=f"width{units}", pointa=WIDTH_SLIDER[0], pointb=WIDTH_SLIDER[1], style="modern",
            interaction_event="always", fmt="%.0f")
        corners = vol.bounds_corners()
        lo_c, hi_c = corners.min(axis=0), corners.max(axis=0)
        quarter = 0.25 * (hi_c - lo_c)
        start = np.ravel(np.column_stack([self.center - quarter, self.center + quarter]))
        roi_was = (c.roi_enabled, c.roi_box)
        self.box_widget = p.add_box_widget(lambda box: self.on_box(box.bounds), bounds=start,
                                           rotation_enabled=False, color="cyan", interaction_event="end")
        # PyVista calls the box callback once on creation: the region stays as it was
        # (off) until the user presses b, and the box is shown only while it is on
        c.roi_enabled, c.roi_box = roi_was
        if not c.roi_enabled:
            self.box_widget.Off()
        clip_was = (c.clip_enabled, c.clip_point, c.clip_normal)
        self.plane_widget = p.add_plane_widget(
            lambda normal, origin: self.on_plane(normal, origin), normal=c.clip_normal, origin=c.clip_point,
            bounds=np.ravel(np.column_stack([lo_c, hi_c])), factor=1.05, color="magenta", outline_translation=False,
            interaction_event="end", outline_opacity=0.0)
        c.clip_enabled, c.clip_point, c.clip_normal = clip_was
        if not c.clip_enabled:
            self.plane_widget.Off()
        light = self.center + 1.2 * self.radius * self.c.light_direction()
        self.light_widget = p.add_sphere_widget(lambda center: self.on_light(center), center=light,
                                                radius=0.06 * self.radius, color="yellow",
                                                interaction_event="end")
        modality = vol.modality.upper()
        if modality in ("CT", "MR", "PT", "NM", "US"):  # patient LPS world: label the axes L, P, S
            p.add_axes(xlabel="L", ylabel="P", zlabel="S", viewport=AXES_VIEWPORT)
        else:
            p.add_axes(viewport=AXES_VIEWPORT)
        self.frame_slider = None
        if c.series is not None and len(c.series) > 1:  # 4-D input: a time slider steps through the frames
            self.frame_slider = p.add_slider_widget(
                lambda v: self.on_frame(v), rng=[0, len(c.series) - 1], value=c.frame_index,
                title=f"frame ({c.series.axis})", pointa=FRAME_SLIDER[0], pointb=FRAME_SLIDER[1], style="modern",
                interaction_event="end", fmt="%.0f")
        self._text("status", "", STATUS_AT, 13, vertical="top")
        for key, at in LETTERS_AT.items():
            justify = {"left": "left", "right": "right"}.get(key, "centered")
            vertical = {"top": "top", "bottom": "bottom"}.get(key, "centered")
            self._text(f"orient_{key}", "", at, 18, color="yellow", justify=justify, vertical=vertical)
        self._help_actor = self._text("help", HELP, HELP_AT, 12)
        self._laid_out_size = tuple(p.ren_win.GetSize())
        self._update_status()

    def _sync_sliders(self, level, width):
        """The controller's window changed (a drag, a preset, a knob): move the sliders to it."""
        for slider, value in ((self.level_slider, level), (self.width_slider, width)):
            rep = slider.GetRepresentation()
            if rep.GetValue() != value:
                if value < rep.GetMinimumValue() or value > rep.GetMaximumValue():
                    rep.SetMinimumValue(min(rep.GetMinimumValue(), value))
                    rep.SetMaximumValue(max(rep.GetMaximumValue(), value))
                rep.SetValue(value)

    def _on_resize(self, *_):
        """Re-lay out the sliders and the axes widget for a new window size (at once)."""
        size = tuple(self.plotter.ren_win.GetSize())
        if size == self._laid_out_size or min(size) <= 0:
            return
        self._laid_out_size = size
        placements = [(self.level_slider, LEVEL_SLIDER), (self.width_slider, WIDTH_SLIDER)]
        if self.frame_slider is not None:
            placements.append((self.frame_slider, FRAME_SLIDER))
        for slider, (a, b) in placements:
            rep = slider.GetRepresentation()
            rep.GetPoint1Coordinate().SetCoordinateSystemToNormalizedDisplay()
            rep.GetPoint1Coordinate().SetValue(a[0], a[1])
            rep.GetPoint2Coordinate().SetCoordinateSystemToNormalizedDisplay()
            rep.GetPoint2Coordinate().SetValue(b[0], b[1])
            rep.Modified()
            slider.Modified()
        for name, actor in self.texts.items():
            actor.GetTextProperty().SetFontSize(self._font_size(self._font_points[name]))
        axes = getattr(self.plotter.renderer, "axes_widget", None)
        if axes is not None:
            axes.SetViewport(*AXES_VIEWPORT)
            axes.Modified()
        self._dirty = True

    def _update_status(self):
        if not self.widgets or "status" not in self.texts:
            return
        # two lines, items apart by a middle dot: VTK's font has no glyph for "|"
        self.texts["status"].SetInput("\n".join(STATUS_SEPARATOR.join(part) for part in self.c.status_parts()))
        labels = self.c.orientation_labels() or {}
        for key in LETTERS_AT:
            self.texts[f"orient_{key}"].SetInput(labels.get(key, ""))

    def _add_keys(self):
        p, c = self.plotter, self.c
        bindings = {
            "i": lambda: self._event(c.toggle_roi_inside),
            "bracketleft": lambda: self._event(lambda: c.set_roi_scale(max(0.0, round(c.roi_scale - 0.1, 3)))),
            "bracketright": lambda: self._event(lambda: c.set_roi_scale(round(c.roi_scale + 0.1, 3))),
            "b": self.toggle_roi,
            "c": lambda: self._event(c.toggle_roi_cap),
            "p": self.toggle_clip,
            "o": self.toggle_projection,
            "n": self.next_preset,
            "m": lambda: self._event(self.c.cycle_blend),
            "r": self.reset_view,
            "k": lambda: print(f"volrend: saved {self.save_image()}", flush=True),
            "h": self.toggle_help,
            "l": self.layout.toggle_slices,
            "t": self.layout.toggle_panel,
        }
        for key, fn in bindings.items():
            p.clear_events_for_key(key, raise_on_missing=False)
            p.add_key_event(key, fn)
        # VTK's interactor style acts on characters of its own (r: reset the camera to
        # every prop's bounds, p: pick, w/s: wireframe ...): an observer of its
        # CharEvent replaces that handling, so only the bindings above act
        self.plotter.iren.style.AddObserver("CharEvent", lambda *_: None)

    def _install_window_drag(self):
        """Ctrl + left drag changes the window width (x) and level (y)."""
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

        # the widgets see a press before the style: a Ctrl + press turns them off until
        # the release, so a window drag that starts on the plane, box or sphere moves the
        # window (and the picture is unobstructed while the window changes)
        paused = []

        def widgets_aside(obj, _event):
            if iren.GetControlKey() and self.widgets:
                for widget in (self.plane_widget, self.box_widget, self.light_widget):
                    if widget.GetEnabled():
                        widget.Off()
                        paused.append(widget)

        def widgets_back(obj, _event):
            while paused:
                paused.pop().On()

        iren.AddObserver("LeftButtonPressEvent", widgets_aside, 10.0)
        iren.AddObserver("LeftButtonReleaseEvent", widgets_back, -10.0)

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
        if value != self.c.level:
            self._event(lambda: self.c.set_window(level=value))

    def on_width(self, value):
        if value != self.c.width:
            self._event(lambda: self.c.set_window(width=value))

    def on_window_drag(self, dx, dy):
        """A Ctrl + drag step of (dx, dy) pixels (display coordinates, y up)."""
        self._event(lambda: self.c.drag_window(dx, dy))

    def on_box(self, bounds):
        b = np.asarray(bounds, dtype=np.float64)
        self._event(lambda: self.c.set_roi_box(b[0::2], b[1::2]))

    def on_plane(self, normal, origin):
        """The plane widget moved: the clip plane follows (and is on)."""
        self._event(lambda: self.c.set_clip(origin, normal))

    def toggle_roi(self):
        """``b``: the region of interest on/off; the box is shown only while it is on."""
        c = self.c
        if not c.roi_enabled and c.roi_box is None and self.widgets:
            box = self._vtk.vtkPolyData()
            self.box_widget.GetPolyData(box)
            b = np.asarray(box.GetBounds(), dtype=np.float64)
            c.roi_box = (tuple(b[0::2]), tuple(b[1::2]))
        self._event(lambda: c.enable_roi(not c.roi_enabled))
        if self.widgets:
            self.box_widget.SetEnabled(c.roi_enabled)
            self.render()

    def toggle_clip(self):
        """``p``: the clip plane on/off, with its widget."""
        c = self.c
        self._event(lambda: c.enable_clip(not c.clip_enabled))
        if self.widgets:
            self.plane_widget.SetEnabled(c.clip_enabled)
            self.render()

    def on_light(self, center):
        d = np.asarray(center, dtype=np.float64) - self.center
        if np.linalg.norm(d) > 0:
            self._event(lambda: self.c.set_light_direction(d / np.linalg.norm(d)))

    def reset_view(self):
        """``r``: the controller's opening view, centred on the volume."""
        self.c.reset_view()
        self.c.camera.to_vtk(self.plotter.camera)
        self.plotter.renderer.ResetCameraClippingRange()
        self._dirty = True
        self.render()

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

    def tick(self, wait: bool = True):
        """One timer tick: the next refinement frame, if any (at most one frame of work;
        ``wait``: after a preview, only once the events paused, see
        :meth:`ViewerController.refine_step`)."""
        if self._dirty or self._camera_changed():
            self._dirty = True
            self.render()
            return True
        img = self.c.refine_step(cancel=lambda: self._dirty, wait=wait)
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
        while self.tick(wait=False):
            pass

    def save_screenshot(self, path=None):
        """Save the window, widgets and all, as PNG (default ``volrend_<time>.png``),
        atomically; returns the path."""
        from volrend.output import atomic_path

        path = Path(path) if path else self.screenshot_dir / time.strftime("volrend_%Y%m%d_%H%M%S.png")
        with atomic_path(path) as tmp:
            self.plotter.screenshot(str(tmp), return_img=False)
        return path

    def save_image(self, path=None):
        """``k``: save the volume image alone (no widgets, no text), refined to the full
        frame, as PNG (default ``volrend_<time>.png`` in :attr:`screenshot_dir`),
        atomically; returns the path."""
        from volrend.output import write_image

        self.refine_all()
        path = Path(path) if path else self.screenshot_dir / time.strftime("volrend_%Y%m%d_%H%M%S.png")
        return write_image(path, self.c.last_image.to_uint8())

    def show(self, tick_ms: int = 30):
        """Open the window and run the event loop until it is closed."""
        iren = self.plotter.iren
        self.plotter.show(title=self.title, interactive_update=True, auto_close=False)
        self.plotter.ren_win.SetWindowName(self.title)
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
    if getattr(args, "clip", None) is not None:
        controller.set_clip(*args.clip)
    viewer = Viewer(controller, off_screen=bool(args.offscreen), title=Path(str(args.input)).name if args.input else None)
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
