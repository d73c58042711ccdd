"""The one thread team that runs every kernel, with Ctrl-C, cancel and progress.

The kernels of this package are serial ``nogil`` numba functions that take their work
items from a shared counter (see :mod:`.work`).  :func:`run` calls one of them on
``numba.get_num_threads()`` Python threads at once (so ``NUMBA_NUM_THREADS`` and
``numba.set_num_threads`` still decide how many), while the calling thread only waits,
in short timeouts.  So:

- Ctrl-C (``KeyboardInterrupt`` in the calling thread) sets the run's cancel flag; the
  kernels check it once per work item, the threads stop within a work item, and the
  interrupt is raised again;
- :func:`cancel` (from any thread, e.g. a timer or a viewer's next event) cancels the
  runs in progress, which then raise :class:`Cancelled`;
- a callback installed with :func:`progress_scope` is called at most about ten times a
  second with ``(items done, items total)`` of the run in progress, and once at its end
  with ``(total, total)``.

A kernel is compiled on the calling thread before the team starts (so a compile is
never done twice, and Ctrl-C interrupts it like any Python code).
"""

import contextlib
import contextvars
import os
import threading
import time
from concurrent.futures import FIRST_EXCEPTION, ThreadPoolExecutor, wait

import numba
import numpy as np

from .work import BLOCK, CANCEL, CTL_SIZE, DONE, TOTAL

# seconds between two looks of the calling thread at a run (progress, Ctrl-C)
POLL_S = 0.1

_progress = contextvars.ContextVar("volrend_progress", default=None)
_lock = threading.Lock()
_pool = None
_pool_size = 0
_active = set()  # the control arrays of the runs in progress (id -> array)


def _after_fork():
    # a forked child (a batch worker) has none of the parent's threads: start a new team
    global _pool, _pool_size, _lock, _crew
    _pool = None
    _pool_size = 0
    _crew = None
    _lock = threading.Lock()
    _active.clear()


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_after_fork)


class Cancelled(RuntimeError):
    """A kernel run was cancelled by :func:`cancel` before it finished (its outputs are
    incomplete)."""


@contextlib.contextmanager
def progress_scope(callback):
    """Report the progress of the kernel runs inside the ``with`` block.

    Parameters
    ----------
    callback : callable ``(done: int, total: int) -> None``, or None
        Called from the calling thread, at most about every :data:`POLL_S` seconds
        while a run lasts, with the work items done and the run's total (monotone within
        a run), and once when the run ends with ``(total, total)``.  None: no reports.
        The scope is a context variable: it follows the thread (and asyncio task) that
        entered it.
    """
    token = _progress.set(callback)
    try:
        yield
    finally:
        _progress.reset(token)


def cancel():
    """Cancel every kernel run in progress (thread-safe).  Each stops within one work
    item of each of its threads and raises :class:`Cancelled` in its caller."""
    with _lock:
        runs = list(_active)
    for ctl in runs:
        ctl[CANCEL] = 1


def _report(callback, ctl, last):
    """Call the progress callback (if any) when a poll's time has passed since ``last``;
    returns the time of the last report."""
    if callback is not None and time.monotonic() - last >= POLL_S * 0.9:
        last = time.monotonic()
        total = int(ctl[TOTAL])
        if total > 0:
            callback(min(int(ctl[DONE]), total), total)
    return last


class _Team:
    """Persistent threads that run one kernel call at a time.

    Each thread blocks on a lock of its own until the caller releases it, runs the
    kernel once and releases its "done" lock, which the caller waits on: two lock
    hand-overs per thread and run, without the futures, queue and waiter objects of a
    ``ThreadPoolExecutor`` (see ``bench/RESULTS.md`` for the per-run cost).
    """

    def __init__(self, size):
        self.size = size
        self.busy = threading.Lock()  # held by the run in progress
        self.broken = False
        self.job = None
        self.results = [None] * size
        self.errors = [None] * size
        self.go = []
        self.done = []
        for i in range(size):
            go, done = threading.Lock(), threading.Lock()
            go.acquire()
            done.acquire()
            self.go.append(go)
            self.done.append(done)
            threading.Thread(target=self._work, args=(i,), daemon=True, name=f"volrend-kernel-{i}").start()

    def _work(self, i):
        go, done = self.go[i], self.done[i]
        while True:
            go.acquire()
            kernel, args = self.job
            try:
                self.results[i] = kernel(*args)
                self.errors[i] = None
            except BaseException as error:  # handed to the caller, which re-raises it
                self.results[i] = None
                self.errors[i] = error
            done.release()

    def run(self, kernel, args, ctl, n, callback):
        """Run ``kernel(*args)`` on the first ``n`` threads and wait (the caller holds
        :attr:`busy`); returns the last thread's result."""
        self.job = (kernel, args)
        started = waited = 0
        try:
            while started < n:
                self.go[started].release()
                started += 1
            last = time.monotonic()
            while waited < n:
                if self.done[waited].acquire(timeout=POLL_S):
                    if self.errors[waited] is not None:
                        ctl[CANCEL] = 1  # one thread failed: stop the others
                    waited += 1
                    continue
                last = _report(callback, ctl, last)
        except BaseException:  # KeyboardInterrupt above all: stop the threads, then re-raise
            ctl[CANCEL] = 1
            try:
                while waited < started:
                    self.done[waited].acquire()
                    waited += 1
            finally:
                if waited < started:  # interrupted again while waiting: never reuse these threads
                    self.broken = True
            raise
        finally:
            self.job = None
        for i in range(n):
            if self.errors[i] is not None:
                error, self.errors[i] = self.errors[i], None
                raise error
        return self.results[n - 1]


_crew = None  # the persistent team (see _Team); the pool serves runs that start while it is busy


def _crew_for(n):
    global _crew
    with _lock:
        if _crew is None or _crew.size < n or _crew.broken:
            _crew = _Team(n)  # a larger team; the old one's threads stay blocked, idle
        return _crew


def _pool_for(n):
    global _pool, _pool_size
    with _lock:
        if _pool is None or _pool_size < n:
            # a new, larger pool; the old one's threads end when idle work runs out
            old = _pool
            _pool = ThreadPoolExecutor(max_workers=n, thread_name_prefix="volrend-kernel")
            _pool_size = n
            if old is not None:
                old.shutdown(wait=False)
        return _pool


def _compile_here(kernel, args):
    """Compile ``kernel`` for ``args`` on the calling thread if it has no compiled
    version yet (the common case after the first frame costs one ``len``)."""
    if kernel.overloads:
        return
    sig = tuple(kernel.typeof_pyval(a) for a in args)
    kernel.compile(sig)


def new_control(block=1):
    """A fresh control array for one run (see :mod:`.work`), ``block`` entries an item."""
    ctl = np.zeros(CTL_SIZE, dtype=np.int64)
    ctl[BLOCK] = max(int(block), 1)
    return ctl


def run(kernel, args, block=1, direct=False, threads=None):
    """Run a ``nogil`` work-item kernel on the team's threads and wait for it.

    Parameters
    ----------
    kernel : numba dispatcher
        Called as ``kernel(*args, ctl)`` by each thread; it takes its work items with
        :func:`.work.first_item` / :func:`.work.next_item` from ``ctl``.
    args : tuple
        The kernel's arguments before ``ctl``.
    block : int
        Entries of the kernel's loop per work item (>= 1).
    direct : bool
        Run it in the calling thread alone (for work so small that starting threads
        costs more; no Ctrl-C or progress until it returns).
    threads : int or None
        Threads to use; None: ``numba.get_num_threads()``.

    Returns
    -------
    The value the kernel returned in the last thread to finish (kernels write their
    results into their output arguments; a few return counts).

    Raises
    ------
    KeyboardInterrupt
        Ctrl-C while waiting: the threads were told to stop and have stopped.
    Cancelled
        :func:`cancel` was called during the run.
    """
    ctl = new_control(block)
    if direct:
        return kernel(*args, ctl)
    n = numba.get_num_threads() if threads is None else max(int(threads), 1)
    _compile_here(kernel, args + (ctl,))
    callback = _progress.get()
    with _lock:
        _active.add(_Key(ctl))
    crew = _crew_for(n)
    if crew.busy.acquire(blocking=False):
        try:
            result = crew.run(kernel, args + (ctl,), ctl, n, callback)
        finally:
            crew.busy.release()
            with _lock:
                _active.discard(_Key(ctl))
        return _finish(ctl, callback, result)
    pool = _pool_for(n)  # another thread's run holds the team: this one goes to the pool
    try:
        futures = [pool.submit(kernel, *args, ctl) for _ in range(n)]
        try:
            last = time.monotonic()
            while True:
                done, pending = wait(futures, timeout=POLL_S, return_when=FIRST_EXCEPTION)
                if not pending or any(f.exception() is not None for f in done):
                    break
                last = _report(callback, ctl, last)
        except BaseException:  # KeyboardInterrupt above all: stop the threads, then re-raise
            ctl[CANCEL] = 1
            wait(futures)
            raise
        if any(not f.done() for f in futures):  # one thread failed: stop the others
            ctl[CANCEL] = 1
            wait(futures)
        result = None
        for f in futures:
            result = f.result()  # re-raises a kernel's exception
    finally:
        with _lock:
            _active.discard(_Key(ctl))
    return _finish(ctl, callback, result)


def _finish(ctl, callback, result):
    if ctl[CANCEL]:
        raise Cancelled("volrend: the kernel run was cancelled")
    if callback is not None:
        total = int(ctl[TOTAL])
        callback(total, total)
    return result


class _Key:
    """A control array as a set member (arrays are not hashable)."""

    __slots__ = ("ctl",)

    def __init__(self, ctl):
        self.ctl = ctl

    def __hash__(self):
        return id(self.ctl)

    def __eq__(self, other):
        return self.ctl is other.ctl

    def __setitem__(self, i, v):
        self.ctl[i] = v
