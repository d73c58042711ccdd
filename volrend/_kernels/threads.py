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

Handing a run to the team and back costs about 80 µs on this 2-vCPU machine (the waits
wake a thread on the other, idle vCPU, twice), where numba's own parallel loop
starts in about 3 µs (its OpenMP threads wait spinning for a while after each loop).
A frame runs six to eight short kernels, so a run marked ``per_frame`` goes to numba's
pool instead (:func:`_launch`: a ``prange`` over the threads, each calling the kernel
through its address) once the last run of that kernel with the same argument types,
scaled by how much its arrays grew, took less than :data:`NATIVE_S`.  Such a run still
stops on :func:`cancel`, but cannot answer Ctrl-C or report progress before it ends, which
its shortness makes moot; a longer one stays on the team (see ``bench/RESULTS.md``,
"numba's pool for a frame's short runs").
"""

import contextlib
import contextvars
import os
import threading
import time
from concurrent.futures import FIRST_EXCEPTION, ThreadPoolExecutor, wait

import numba
import numpy as np
from numba import _dispatcher
from numba.core import types as numba_types

from .work import BLOCK, CANCEL, CTL_SIZE, DONE, TOTAL

# seconds between two looks of the calling thread at a run (progress, Ctrl-C)
POLL_S = 0.1

# A ``per_frame`` run predicted to take less than this many seconds goes to numba's pool.
NATIVE_S = 0.1

_progress = contextvars.ContextVar("volrend_progress", default=None)
_lock = threading.Lock()
_pool = None
_pool_size = 0
_active = set()  # the control arrays of the runs in progress (id -> array)


def _after_fork():
    # a forked child (a batch worker) has none of the parent's threads: start a new team;
    # GNU OpenMP does not survive a fork once started, so a child whose parent used
    # numba's pool runs everything on its own team
    global _pool, _pool_size, _lock, _crew, _native_lock, _native_ok
    _pool = None
    _pool_size = 0
    _crew = None
    _lock = threading.Lock()
    _native_lock = threading.Lock()
    _native_ok = _native_ok and not _native_used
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
                kernel(*args)
                self.errors[i] = None
            except BaseException as error:  # handed to the caller, which re-raises it
                self.errors[i] = error
            done.release()

    def run(self, kernel, args, ctl, n, callback):
        """Run ``kernel(*args)`` on the first ``n`` threads and wait (the caller holds
        :attr:`busy`)."""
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


_crew = None  # the persistent team (see _Team); the overflow pool serves runs that start while it is busy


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
            # a new, larger overflow pool; the old one's threads end when idle work runs out
            old = _pool
            _pool = ThreadPoolExecutor(max_workers=n, thread_name_prefix="volrend-kernel")
            _pool_size = n
            if old is not None:
                old.shutdown(wait=False)
        return _pool


@numba.njit(parallel=True, cache=True, nogil=True)
def _launch(kernel, args, ctl, n):
    """Call ``kernel(*args, ctl)`` once on each of ``n`` threads of numba's pool (the
    calling thread among them) and wait; ``kernel`` is a first-class function
    (:class:`_Address`), so one compile serves every kernel of the same signature, and
    numba's cache keys it on the types alone."""
    for _ in numba.prange(n):
        kernel(*args, ctl)


class _Address(numba_types.WrapperAddressProtocol):
    """A compiled kernel as a first-class function: its native address and signature.
    numba reads the address from here each call, where a dispatcher passed as such
    would be looked up in LLVM's symbol table each time (about 20 µs)."""

    def __init__(self, address, signature):
        self._address = address
        self._signature = signature

    def __wrapper_address__(self):
        return self._address

    def signature(self):
        return self._signature


class _Record:
    """What :func:`run` knows of one ``per_frame`` kernel and argument types: the seconds
    and array sizes of its last run, and its launch on numba's pool once prepared
    (``launch`` False where it cannot have one)."""

    __slots__ = ("seconds", "sizes", "launch", "address")

    def __init__(self):
        self.seconds = None
        self.sizes = None
        self.launch = None
        self.address = None

    def predict(self, sizes):
        """The seconds a run on arrays of ``sizes`` elements should take: the last run's,
        times the largest growth of an array; None before the first run."""
        if self.seconds is None or len(sizes) != len(self.sizes):
            return None
        growth = 1.0
        for now, then in zip(sizes, self.sizes):
            if now > then * growth:
                growth = now / max(then, 1)
        return self.seconds * growth

    def prepare(self, kernel, args, ctl):
        """Compile (or load from numba's cache) the launch for this kernel's signature;
        ``launch`` becomes its entry point, or False where the kernel cannot be passed as
        a first-class function."""
        self.launch = False
        cres = kernel.overloads.get(tuple(kernel.typeof_pyval(a) for a in args + (ctl,)))
        if cres is None:  # the team's call converted the arguments to another overload
            return
        try:
            address = cres.library.get_pointer_to_function(cres.fndesc.llvm_cfunc_wrapper_name)
            function = numba_types.FunctionType(cres.signature)
            entry = _launch.compile((function, numba.typeof(args), numba.typeof(ctl), numba_types.int64))
        except Exception:  # noqa: BLE001 - a type numba cannot pass this way: the team runs it
            return
        self.address = _Address(address, cres.signature)
        self.launch = entry


_records = {}  # (kernel, fingerprint of its arguments' types) -> _Record
_native_lock = threading.Lock()  # one launch on numba's pool at a time (its workqueue layer needs it)
_native_ok = True  # False in a forked child of a parent that used numba's pool
_native_used = False
_layer_checked = False  # whether _check_layer has run
_counts = {"team": 0, "numba": 0, "direct": 0}


def run_counts():
    """How many runs took each way so far: ``{"team": n, "numba": n, "direct": n}``
    (the thread team or its overflow pool, numba's thread pool, the calling thread
    alone)."""
    return dict(_counts)


def _sizes(args):
    return tuple(a.size for a in args if isinstance(a, np.ndarray))


def _record(kernel, args):
    try:
        key = (kernel, _dispatcher.compute_fingerprint(args))
    except Exception:  # noqa: BLE001 - an argument numba has no fingerprint for: never pooled
        return None
    record = _records.get(key)
    if record is None:
        record = _records[key] = _Record()
    return record


def _run_native(kernel, record, args, ctl, n):
    """Run on numba's pool and return the run's seconds (the launch's compile, if any,
    not counted); None (nothing run) when another thread's run holds numba's pool, or the
    kernel cannot be launched there."""
    global _native_used
    if not _native_lock.acquire(blocking=False):
        return None
    try:
        if record.launch is None:
            record.prepare(kernel, args, ctl)
        if record.launch is False:
            return None
        key = _Key(ctl)
        with _lock:
            _active.add(key)
        start = time.perf_counter()
        try:
            _native_used = True
            record.launch(record.address, args, ctl, n)
        finally:
            seconds = time.perf_counter() - start
            with _lock:
                _active.discard(key)
        if not _layer_checked:
            _check_layer()
    finally:
        _native_lock.release()
    return seconds


def _check_layer():
    """After the first launch on numba's pool: keep using it only on a threading layer
    whose threads wait spinning between loops.  numba's own ``workqueue`` layer (chosen
    where neither OpenMP nor TBB is installed) wakes its threads from sleep each loop:
    an empty run cost 92-120 µs there against the team's 68-87 µs."""
    global _layer_checked, _native_ok
    _layer_checked = True
    if numba.threading_layer() not in ("omp", "tbb"):
        _native_ok = False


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


def run(kernel, args, block=1, direct=False, threads=None, per_frame=False):
    """Run a ``nogil`` work-item kernel on several threads and wait for it.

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
    per_frame : bool
        The kernel runs once or more in every frame: once its last run with these
        argument types (scaled by its arrays' growth) took less than
        :data:`NATIVE_S`, this one goes to numba's pool, where a run costs about
        10 µs more than its work (the Python around it included) instead of the team's
        80 µs (see the module's docstring).

    Returns
    -------
    None.  Kernels write their results into their output arguments.

    Raises
    ------
    KeyboardInterrupt
        Ctrl-C while waiting on the team: its threads were told to stop and have
        stopped.
    Cancelled
        :func:`cancel` was called during the run.
    """
    ctl = new_control(block)
    if direct:
        _counts["direct"] += 1
        kernel(*args, ctl)
        return None
    n = numba.get_num_threads() if threads is None else max(int(threads), 1)
    _compile_here(kernel, args + (ctl,))
    callback = _progress.get()
    record = _record(kernel, args) if per_frame and _native_ok else None
    sizes = None
    if record is not None:
        sizes = _sizes(args)
        predicted = record.predict(sizes)
        if predicted is not None and predicted < NATIVE_S:
            seconds = _run_native(kernel, record, args, ctl, n)
            if seconds is not None:
                record.seconds, record.sizes = seconds, sizes
                _counts["numba"] += 1
                return _finish(ctl, callback)
    start = time.perf_counter()
    _run_team(kernel, args, ctl, n, callback)
    if record is not None:
        record.seconds, record.sizes = time.perf_counter() - start, sizes
    _counts["team"] += 1
    return _finish(ctl, callback)


def _run_team(kernel, args, ctl, n, callback):
    """Run on the persistent team, or on the overflow thread pool when another thread's
    run holds the team."""
    with _lock:
        _active.add(_Key(ctl))
    crew = _crew_for(n)
    if crew.busy.acquire(blocking=False):
        try:
            crew.run(kernel, args + (ctl,), ctl, n, callback)
        finally:
            crew.busy.release()
            with _lock:
                _active.discard(_Key(ctl))
        return
    pool = _pool_for(n)  # another thread's run holds the team: this one goes to the overflow pool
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
        for f in futures:
            f.result()  # re-raises a kernel's exception
    finally:
        with _lock:
            _active.discard(_Key(ctl))


def _finish(ctl, callback):
    if ctl[CANCEL]:
        raise Cancelled("volrend: the kernel run was cancelled")
    if callback is not None:
        total = int(ctl[TOTAL])
        callback(total, total)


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
