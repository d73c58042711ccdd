"""Progress of one long frame on stderr: a tqdm bar that appears only after about two seconds.

:class:`DelayedBar` is a callback ``(done, total)``; it shows nothing until ``delay``
seconds have passed since it was made, then a bar on stderr, which :meth:`DelayedBar.close`
clears.  :func:`frame_progress` makes one for ``Renderer.render(scene, progress=bar)``,
which connects it to the ray kernels through
``volrend._kernels.threads.progress_scope(callback)`` (the
kernels then call the callback about ten times a second with their items done and
the items in all).
Turntables keep their per-frame bar in :mod:`volrend_app.cli`.
"""

from __future__ import annotations

import contextlib
import sys
import threading
import time

DELAY_S = 2.0
"""Seconds a frame must have taken before its bar appears."""


class DelayedBar:
    """A ``(done, total)`` callback drawing a tqdm bar once ``delay`` seconds have passed.

    Parameters
    ----------
    delay : float
        Seconds after construction before anything is drawn.
    desc : str
        The bar's label.
    stream : file-like, optional
        Where the bar is drawn (default ``sys.stderr``).
    unit : str
        What ``done`` and ``total`` count (the kernels count items of work, e.g. ray blocks).

    Attributes
    ----------
    shown : bool
        Whether the bar was ever drawn.
    """

    def __init__(self, delay: float = DELAY_S, desc: str = "rendering", stream=None, unit: str = "it"):
        self.delay = float(delay)
        self.desc = desc
        self.stream = stream
        self.unit = unit
        self.shown = False
        self._bar = None
        self._t0 = time.monotonic()
        self._lock = threading.Lock()
        self._closed = False

    def __call__(self, done, total) -> None:
        """Report ``done`` of ``total`` items (ints ≥ 0; ``total`` may change between calls, and
        a ``done`` below the last one starts the count again: the next kernel run of the frame)."""
        with self._lock:
            if self._closed:
                return
            if self._bar is not None and int(done) < self._bar.n:
                # the frame's next kernel run counts from 0 again: a fresh bar, whose rate
                # does not start from the last run's (tqdm's reset() then showed negative rates)
                self._bar.close()
                self._bar = None
            if self._bar is None:
                if time.monotonic() - self._t0 < self.delay:
                    return
                from tqdm import tqdm

                self._bar = tqdm(total=int(total), initial=int(done), desc=self.desc, unit=self.unit, leave=False,
                                 file=self.stream if self.stream is not None else sys.stderr,
                                 dynamic_ncols=True)
                self.shown = True
            bar = self._bar
            if int(total) != bar.total:
                bar.total = int(total)
            step = int(done) - bar.n
            if step:
                bar.update(step)

    def close(self) -> None:
        """Clear the bar (if it was drawn); later calls do nothing."""
        with self._lock:
            self._closed = True
            if self._bar is not None:
                self._bar.close()
                self._bar = None


@contextlib.contextmanager
def frame_progress(enabled: bool = True, delay: float = DELAY_S, desc: str = "rendering", stream=None):
    """Show a delayed bar for the frames rendered inside this block, where the core reports progress.

    Parameters
    ----------
    enabled : bool
        False (``--quiet``, or a turntable with its own bar): no bar, nothing installed.
    delay, desc, stream
        As for :class:`DelayedBar`; each frame of the block shares one bar.

    Yields
    ------
    DelayedBar or None
        None when disabled.
    """
    if not enabled:
        yield None
        return
    bar = DelayedBar(delay=delay, desc=desc, stream=stream)
    try:
        yield bar  # pass it as ``Renderer.render(scene, progress=bar)``: the rays report, not the stages
    finally:
        bar.close()
