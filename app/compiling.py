"""Watch numba compile the rendering kernels: a one-line notice the first time, and the time it took.

numba fires a ``numba:compile`` event around every real compilation of a dispatcher;
loading a kernel from numba's on-disk cache fires none.  :class:`CompileWatch`
listens to it (``numba.core.event.register``), so

* the first compile of a run prints one line to stderr (unless ``quiet``), e.g.
  ``volrend: compiling the rendering kernels for first use (once; later runs load them from the cache) ...``;
* ``seconds`` sums the wall time of the outermost compiles (a kernel's compile also
  compiles the functions it calls, whose nested events are not counted twice) and
  ``count`` counts every compiled specialisation, nested ones included.

The render command installs it around its work only (never for ``--help``) and
records both in the ``startup`` record of ``--stats-json``, which ``volrend bench
startup`` reads.
"""

from __future__ import annotations

import sys
import threading
import time

NOTICE = ("volrend: compiling the rendering kernels for first use "
          "(once; later runs load them from numba's cache) ...")


class CompileWatch:
    """A context manager that listens to numba's compile events while it is active.

    Parameters
    ----------
    quiet : bool
        Do not print the notice.
    stream : file-like, optional
        Where the notice goes (default ``sys.stderr`` at the time of the first compile).

    Attributes
    ----------
    seconds : float
        Wall time spent in outermost compiles, s.
    count : int
        Compiled specialisations (a kernel and every jitted function it calls).
    noticed : bool
        Whether the notice was printed.
    """

    def __init__(self, quiet: bool = False, stream=None):
        self.quiet = quiet
        self.stream = stream
        self.seconds = 0.0
        self.count = 0
        self.noticed = False
        self._depth = 0
        self._start = 0.0
        self._lock = threading.Lock()
        self._registered = False

    def _listener(self):
        from numba.core import event

        watch = self

        class Listener(event.Listener):
            def on_start(self, ev):
                watch._on_start()

            def on_end(self, ev):
                watch._on_end()

        return Listener()

    def _on_start(self):
        with self._lock:
            self.count += 1
            self._depth += 1
            if self._depth == 1:
                self._start = time.perf_counter()
            first = not self.noticed and not self.quiet
            if first:
                self.noticed = True
        if first:
            stream = self.stream if self.stream is not None else sys.stderr
            print(NOTICE, file=stream, flush=True)

    def _on_end(self):
        with self._lock:
            self._depth = max(0, self._depth - 1)
            if self._depth == 0:
                self.seconds += time.perf_counter() - self._start

    def __enter__(self):
        from numba.core import event

        self._listener_obj = self._listener()
        event.register("numba:compile", self._listener_obj)
        self._registered = True
        return self

    def __exit__(self, *exc):
        if self._registered:
            from numba.core import event

            event.unregister("numba:compile", self._listener_obj)
            self._registered = False
        return False

    def record(self) -> dict:
        """``{"compile_ms": float, "compiles": int}`` for a stats JSON."""
        return {"compile_ms": 1e3 * self.seconds, "compiles": self.count}
