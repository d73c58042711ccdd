"""The viewer's controller: the interactive state, and what each event recomputes.

The PyVista window only forwards events here; this object turns them into scenes,
asks the core for frames and keeps the refinement going.  It never touches VTK, so
tests drive it directly.  Frames follow thesis ch. 6: during an interaction each
event yields one cheap adaptively sampled frame (ch. 4, one-shot); once events stop,
:meth:`refine_step` sharpens the picture one refinement frame at a time until every
pixel is ray-cast, and any new event abandons the refinement at once.  The frame of an
event that changes per-voxel stages (window, region of interest, clip plane) comes from
a preview volume averaged over 2³ voxels; the refinement then starts from the full
volume.  Conventions follow radiology stations: Ctrl + drag as
``vtkInteractorStyleImage`` (horizontal width, vertical level), ``n`` cycles the presets
of the volume's modality, listeners keep the window's sliders in step.
"""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np

from volrend.adaptive import AdaptiveSampler, default_schedule
from volrend.camera import Camera, orbit_camera
from volrend.errors import SceneError
from volrend.registry import Preset, available_presets, get_preset
from volrend import Renderer
from volrend.scene import ClipPlane, Light, RegionBoundaries, RegionOfInterest, Scene, Tissue

def default_preset(volume) -> Preset:
    """The preset for a volume's modality, else one built from its histogram.

    The histogram preset puts a semi-transparent boundary at the 60th percentile of
    the values and an opaque one at the 95th, with the window spanning the 50th to
    the 99.5th percentile.
    """
    from volrend.registry import default_preset_for

    return default_preset_for(volume.modality) or histogram_preset(volume)


def histogram_preset(volume) -> Preset:
    """A region-boundary classification placed by the data's percentiles."""
    sample = volume.data.ravel()[:: max(1, volume.data.size // 1_000_000)]
    p50, p60, p95, p995 = np.percentile(sample, [50, 60, 95, 99.5])
    lo, hi = float(p50), float(max(p995, p50 + 1e-6))
    mid = float(np.clip(p60, lo + 1e-6 * (hi - lo + 1), hi))
    top = float(np.clip(p95, mid + 1e-6 * (hi - lo + 1), hi + 1e-3 * (hi - lo + 1)))
    if not lo < mid < top:
        lo, mid, top = lo, lo + (hi - lo) / 3 + 1e-9, lo + 2 * (hi - lo) / 3 + 2e-9
    cls = RegionBoundaries((Tissue(lo, 0.0, 0.8), Tissue(mid, 0.3, (0.9, 0.8, 0.7)), Tissue(top, 1.0, 1.0)),
                           window=(0.5 * (lo + top), top - lo))
    return Preset(name="histogram", classification=cls, description="placed by the data's percentiles")


class ViewerController:
    """State of one viewing session and the frames it produces.

    Parameters
    ----------
    volume : Volume
    preset : Preset or str, optional
        Default: :func:`default_preset`.
    size : (width, height)
        Image size in pixels.
    camera : Camera, optional
        Default: an orbit camera framing the volume.
    series : VolumeSeries, optional
        The 4-D input ``volume`` is a frame of; :meth:`set_frame` steps through it
        (the viewer's time slider).
    preview : bool
        Draw the interactive frame of a classification-side event (the window, the
        region of interest, the clip plane) from the volume averaged over 2³ voxels
        (:data:`PREVIEW_FACTOR`): every per-voxel stage then costs an eighth.  The
        refinement that follows starts with the full-resolution frame, so the final
        image is the full render's, pixel for pixel.  Rotations and light moves, which
        reuse the full volume's stages, always use the full volume.

    Attributes
    ----------
    level, width : float
        The two-knob window (data units).
    last_image : Image or None
        The most recent frame.
    last_stats : dict
        Its stats, plus ``stage`` ("interactive", "refine i/n" or "done").
    clip_point, clip_normal : (3,) tuple
        The clip plane (world mm; the normal points toward the half kept), used while
        ``clip_enabled``.
    """

    #: voxels per axis averaged into one of the preview volume (see ``preview``)
    PREVIEW_FACTOR = 2
    #: (value, gradient magnitude) bins of the preview's opacity table (the full volume's: 4096 x 512)
    PREVIEW_TABLE_BINS = (1024, 128)
    #: after a preview, the full volume's frame waits until no event came for this long
    #: (seconds): a pause between two mouse moves of a drag does not start it
    REFINE_DELAY_S = 0.2

    #: a window drag across the whole image changes a knob by the current width ...
    DRAG_SPAN_WIDTHS = 1.0
    #: ... but by at least this fraction of the data range (so a narrow window still moves)
    DRAG_FLOOR = 1.0 / 100.0

    def __init__(self, volume, preset=None, size=(512, 512), camera=None, series=None, preview: bool = True):
        self.series = series
        self.frame_index = 0 if series is None else next((k for k, f in enumerate(series.frames) if f is volume), 0)
        self.volume = volume
        self.renderer = Renderer(volume)
        if isinstance(preset, str):
            preset = get_preset(preset)
        self.preset = preset or default_preset(volume)
        # a preset from a file or the histogram stays in the n-cycle beside the registered ones
        self._own_presets = {} if self.preset.name in available_presets() else {self.preset.name: self.preset}
        self.size = (int(size[0]), int(size[1]))
        level, width = volume.default_window or self.preset.classification.window
        self.level, self.width = float(level), float(width)
        self.camera = camera or orbit_camera(volume)
        self.shading = self.preset.shading
        self.roi_box = None
        self.roi_enabled = False
        self.roi_inside = True
        self.roi_scale = 0.0
        self.roi_cap = False
        self.clip_enabled = False
        self.clip_point = tuple(float(v) for v in volume.center)
        self.clip_normal = (0.0, 1.0, 0.0)  # keeps the posterior half: the default view looks along +y
        self._window_listeners = []
        self.blend = self.preset.blend  # composite, or a projection (m cycles them)
        self.generation = 0
        self._sampler = None
        self.preview = bool(preview)
        self._preview_renderer = None
        self._preview_sampler = None
        self._preview_pending = False  # the last event asks for a preview frame
        self._showing_preview = False  # the frame shown is a preview: refinement starts at full resolution
        self._last_event = 0.0  # perf_counter() of the last event
        self._schedule = default_schedule(*self.size)
        self._step = 0
        self.last_image = None
        self.last_stats = {}

    # ------------------------------------------------------------------ scene
    def scene(self) -> Scene:
        """The scene for the current state."""
        roi = None
        if self.roi_enabled and self.roi_box is not None:
            roi = RegionOfInterest(self.roi_box[0], self.roi_box[1], scale=self.roi_scale,
                                   inside=self.roi_inside, cap=self.roi_cap)
        composite = self.blend == "composite"
        clip = ClipPlane(self.clip_point, self.clip_normal) if self.clip_enabled and composite else None
        return Scene(self.preset.classification_for(self.level, self.width), self.camera, shading=self.shading,
                     image_size=self.size, roi=roi if composite else None, blend=self.blend, clip=clip)

    def _changed(self, preview: bool = False):
        """Any event: abandon the refinement in progress.  ``preview``: the event changes
        per-voxel stages (classification, region, clip), so its frame may be a preview."""
        self.generation += 1
        self._step = 0
        self._preview_pending = preview and self.preview
        self._last_event = time.perf_counter()

    # ------------------------------------------------------------------ events
    def add_window_listener(self, listener):
        """Call ``listener(level, width)`` after every change of the window, whatever made
        it (a knob, a drag, a preset): the viewer keeps its sliders in step this way."""
        self._window_listeners.append(listener)

    def _window_changed(self):
        for listener in self._window_listeners:
            listener(self.level, self.width)

    def set_window(self, level=None, width=None):
        """Set the two-knob window (data units); ``None`` keeps a knob."""
        if level is not None:
            self.level = float(level)
        if width is not None:
            if not width > 0:
                raise SceneError(f"window width must be positive, got {width}")
            self.width = float(width)
        self._changed(preview=True)
        self._window_changed()

    def drag_gain(self) -> tuple:
        """Window change per pixel of a window drag, (horizontal, vertical), data units.

        A drag across the whole image (width, resp. height, in pixels) changes a knob by
        :data:`DRAG_SPAN_WIDTHS` times the current window width, and by at least
        :data:`DRAG_FLOOR` of the data range: fine control on a narrow window, fast on
        a wide one, the same feel at any image size.
        """
        lo, hi = self.volume.value_range
        span = self.DRAG_SPAN_WIDTHS * max(self.width, self.DRAG_FLOOR * max(hi - lo, 1e-6))
        return span / max(self.size[0], 1), span / max(self.size[1], 1)

    def drag_window(self, dx: float, dy: float):
        """A mouse drag with the window modifier, as ``vtkInteractorStyleImage`` and most
        PACS viewers: horizontal changes the width (contrast; right widens), vertical
        moves the level (brightness of the ramps; up raises it).

        Parameters
        ----------
        dx, dy : float
            The pointer's move in pixels, VTK display coordinates (x right, y up).
        """
        gain_x, gain_y = self.drag_gain()
        lo, hi = self.volume.value_range
        smallest = 1e-3 * max(hi - lo, 1e-6)
        self.width = max(self.width + dx * gain_x, smallest)
        self.level += dy * gain_y
        self._changed(preview=True)
        self._window_changed()

    def set_camera(self, camera: Camera):
        self.camera = camera
        self._changed()

    BLENDS = ("composite", "mip", "minip", "average", "attenuated-mip")

    def cycle_blend(self) -> str:
        """The next blend mode (composite → MIP → MinIP → average → attenuated MIP →
        composite); returns it.
        The window's two knobs keep working: for projections they map the projected value
        to gray."""
        self.blend = self.BLENDS[(self.BLENDS.index(self.blend) + 1) % len(self.BLENDS)]
        self._changed()
        return self.blend

    def toggle_projection(self):
        """Switch between orthographic and perspective projection."""
        self.camera = replace(self.camera, parallel_projection=not self.camera.parallel_projection)
        self._changed()

    def reset_view(self):
        """The opening view (``r``): the volume centred and framed, from the patient's front,
        keeping the projection."""
        self.camera = orbit_camera(self.volume, perspective=not self.camera.parallel_projection)
        self._changed()

    def set_clip(self, point, normal):
        """Place the clip plane (world mm; ``normal`` toward the half kept) and turn it on.

        Raises
        ------
        SceneError
            A point or normal that is not 3 finite numbers, or a zero normal.
        """
        plane = ClipPlane(point, normal)  # validates and normalizes
        self.clip_point, self.clip_normal = plane.point, plane.normal
        self.clip_enabled = True
        self._changed(preview=True)

    def enable_clip(self, on: bool = True):
        """Turn the clip plane on or off (``p``), keeping where it is."""
        self.clip_enabled = bool(on)
        self._changed(preview=True)

    def set_roi_box(self, box_min, box_max):
        """Place the region of interest (world coordinates) and turn it on."""
        self.roi_box = (tuple(float(v) for v in box_min), tuple(float(v) for v in box_max))
        self.roi_enabled = True
        self._changed(preview=True)

    def enable_roi(self, on: bool = True):
        self.roi_enabled = bool(on)
        self._changed(preview=True)

    def toggle_roi_inside(self):
        """Apply the scale inside the box, or outside it."""
        self.roi_inside = not self.roi_inside
        self._changed(preview=True)

    def set_roi_scale(self, scale: float):
        if not scale >= 0:
            raise SceneError(f"region-of-interest scale must be >= 0, got {scale}")
        self.roi_scale = float(scale)
        self._changed(preview=True)

    def toggle_roi_cap(self):
        self.roi_cap = not self.roi_cap
        self._changed(preview=True)

    def set_light_direction(self, direction):
        """Point the (first) light along ``direction`` (world, toward the light)."""
        d = np.asarray(direction, dtype=np.float64)
        lights = list(self.shading.lights) or [Light()]
        lights[0] = replace(lights[0], direction=tuple(d), follow_camera=False)
        self.shading = replace(self.shading, lights=tuple(lights))
        self._changed()

    def light_direction(self) -> np.ndarray:
        """World direction toward the first light, (3,)."""
        if not self.shading.lights:
            return -self.camera.basis()[0]
        return self.shading.lights[0].world_direction(self.camera)

    def preset_names(self) -> list:
        """The presets ``n`` cycles, sorted: those whose modality fits the volume, plus the one it opened with
        (from a file or the histogram) and the current one."""
        from volrend.registry import presets_for_modality

        # the viewer composites: the projection presets (ct-mip ...) are for --blend
        names = set(presets_for_modality(self.volume.modality, "composite")) | set(self._own_presets) | {self.preset.name}
        return sorted(names)

    def next_preset(self) -> str:
        """Switch to the next preset that fits the volume's modality; returns its name."""
        names = self.preset_names()
        i = (names.index(self.preset.name) + 1) % len(names)
        if names[i] != self.preset.name:
            self.set_preset(names[i])
        return self.preset.name

    def set_preset(self, name):
        """Switch classification and shading (a registered name or a Preset); the window resets to the preset's."""
        own = getattr(self, "_own_presets", {})
        self.preset = name if isinstance(name, Preset) else own[name] if name in own else get_preset(name)
        self.shading = self.preset.shading
        self.level, self.width = self.preset.classification.window
        self._changed()
        self._window_changed()

    def set_frame(self, index: int):
        """Show frame ``index`` of the 4-D series (same camera, window and preset).

        Raises
        ------
        VolumeError
            Without a series, or an index out of range.
        """
        from volrend.errors import VolumeError

        if self.series is None:
            raise VolumeError("this volume is not part of a 4-D series")
        volume = self.series.frame(index)
        self.frame_index = int(index) % len(self.series)
        if volume is not self.volume:
            self.volume = volume
            self.renderer = Renderer(volume)
            self._sampler = None
            self._preview_renderer = self._preview_sampler = None
        self._changed()

    def set_size(self, width: int, height: int):
        self.size = (int(width), int(height))
        self._schedule = default_schedule(*self.size)
        self._sampler = self._preview_sampler = None
        self._changed()

    # ------------------------------------------------------------------ frames
    def interactive_frame(self):
        """The cheap frame for the current state (first step of the schedule), from the
        preview volume after a classification-side event (see ``preview``).

        Returns
        -------
        AdaptiveImage
        """
        t = time.perf_counter()
        scene = self.scene()
        step = self._schedule[0]
        self._sampler_generation = self.generation
        if self._preview_pending:
            img = self._preview_sampler_for(scene).frame(step, copy=True)
            self._showing_preview = True
            self._step = 0
            self._finish(img, "preview", t)
            return img
        self._showing_preview = False
        img = self._full_sampler_for(scene).frame(step, copy=True)
        self._step = 1
        self._finish(img, "interactive", t)
        return img

    def _full_sampler_for(self, scene):
        if self._sampler is None:
            self._sampler = AdaptiveSampler(self.renderer, scene)
        else:
            self._sampler.reset(scene)
        return self._sampler

    def _preview_sampler_for(self, scene):
        from volrend.resample import downsampled

        if self._preview_renderer is None:
            # the full volume's reference spacing: opacities per unit of the same length
            # and coarser tables: a window move rebuilds them, at a cost independent of the volume
            self._preview_renderer = Renderer(downsampled(self.volume, self.PREVIEW_FACTOR),
                                              lut_bins=self.PREVIEW_TABLE_BINS,
                                              reference_spacing=self.renderer.reference_spacing)
            self._preview_sampler = None
        if self._preview_sampler is None:
            self._preview_sampler = AdaptiveSampler(self._preview_renderer, scene)
        else:
            self._preview_sampler.reset(scene)
        return self._preview_sampler

    @property
    def refining(self) -> bool:
        """True while refinement frames remain for the current state."""
        if getattr(self, "_sampler_generation", -1) != self.generation:
            return False
        if self._showing_preview:
            return True
        return self._sampler is not None and 0 < self._step < len(self._schedule)

    def refine_step(self, cancel=None, wait: bool = True):
        """The next refinement frame, or None when there is nothing left to refine (or,
        after a preview, nothing yet: see ``wait``).

        After a preview frame the first refinement frame is the full volume's
        interactive frame; with ``wait`` it comes only once no event came for
        :data:`REFINE_DELAY_S` (before that this returns None and :attr:`refining`
        stays True).  ``cancel`` (callable → bool) is polled between subdivision levels.
        """
        if not self.refining:
            return None
        if wait and self._showing_preview and time.perf_counter() - self._last_event < self.REFINE_DELAY_S:
            return None
        t = time.perf_counter()
        gen = self.generation
        stop = lambda: (cancel is not None and cancel()) or gen != self.generation  # noqa: E731
        if self._showing_preview:
            img = self._full_sampler_for(self.scene()).frame(self._schedule[0], cancel=stop, copy=True)
            if img is None:
                return None
            self._showing_preview = False
            self._step = 1
        else:
            img = self._sampler.frame(self._schedule[self._step], cancel=stop, copy=True)
            if img is None:
                return None
            self._step += 1
        stage = "done" if self._step == len(self._schedule) else f"refine {self._step}/{len(self._schedule)}"
        self._finish(img, stage, t)
        return img

    def refine_all(self):
        """Run the refinement to the end; returns the final (full) frame."""
        img = self.last_image if self.last_image is not None and not self.refining else None
        while self.refining:
            img = self.refine_step(wait=False)
        return img

    def _finish(self, img, stage, t):
        self.last_image = img
        self.last_stats = dict(img.stats, stage=stage, frame_ms=1e3 * (time.perf_counter() - t),
                               level=self.level, width=self.width)

    PATIENT_MODALITIES = ("CT", "MR", "PT", "NM", "US", "CR", "DX", "XA")

    def orientation_labels(self):
        """Patient directions at the image edges, as radiology viewers show them.

        World coordinates are patient LPS (x toward the patient's left, y posterior,
        z superior).  Returns ``{"left", "right", "top", "bottom"}`` → letters such as
        ``"R"`` or ``"LP"`` (obliques: the components above 30 % of the direction,
        largest first), or None when the volume is not in a patient frame.
        """
        if self.volume.modality.upper() not in self.PATIENT_MODALITIES:
            return None
        _, right, up = self.camera.basis()

        def letters(v):
            names = (("L", "R"), ("P", "A"), ("S", "I"))
            order = np.argsort(-np.abs(v))
            out = [names[a][0 if v[a] > 0 else 1] for a in order if abs(v[a]) > 0.3 * np.abs(v).max()]
            return "".join(out[:2])

        return {"right": letters(right), "left": letters(-right), "top": letters(up), "bottom": letters(-up)}

    def status_parts(self) -> tuple:
        """What the window's status says, as two groups of items: (the frame: stage, time,
        rays, window), (what is drawn: preset, blend mode, projection, ROI, clip plane,
        4-D frame)."""
        s = self.last_stats
        units = f" {self.volume.units}" if self.volume.units else ""
        frame = [s.get("stage", "-"), f"{s.get('frame_ms', 0):.0f} ms", f"{s.get('percent_rays', 0):.0f}% rays",
                 f"L {self.level:.0f}{units} W {self.width:.0f}{units}"]
        drawn = [self.preset.name]
        if self.blend != "composite":
            drawn.append({"average": "AVG", "attenuated-mip": "attenuated MIP"}.get(self.blend, self.blend.upper()))
        drawn.append("ortho" if self.camera.parallel_projection else "persp")
        if self.roi_enabled and self.roi_box is not None:
            drawn.append(f"ROI {'inside' if self.roi_inside else 'outside'} x{self.roi_scale:g}"
                         f"{' cap' if self.roi_cap else ''}")
        if self.clip_enabled:
            drawn.append("clip" if self.blend == "composite" else "clip (composite only)")
        if self.series is not None and len(self.series) > 1:
            drawn.append(f"frame {self.frame_index}: {self.series.label_text(self.frame_index)}")
        return tuple(frame), tuple(drawn)

    def status_line(self) -> str:
        """One line for logs and tests: :meth:`status_parts` joined by ``" | "``."""
        frame, drawn = self.status_parts()
        return " | ".join(frame + drawn)
