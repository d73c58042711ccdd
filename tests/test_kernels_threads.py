"""The kernels' thread team: every item once, cancel, Ctrl-C and progress."""

import _thread
import signal
import threading
import time

import numba as nb
import numpy as np
import pytest

from volrend._kernels import threads
from volrend._kernels.work import first_item, next_item


@nb.njit(nogil=True)
def _slow_items(out, spin, ctl):
    """Mark each entry of ``out`` with 1 + the times it was visited, spinning ``spin``
    iterations per entry (a kernel whose length the test controls)."""
    n = out.shape[0]
    i0, i1 = first_item(ctl, n)
    while i0 < i1:
        for i in range(i0, i1):
            x = 0.0
            for k in range(spin):
                x += np.sqrt(k + x)
            out[i] += 1 + (x < 0.0)  # x >= 0: adds 1, and the loop cannot be optimised away
        i0, i1 = next_item(ctl, n)


def _seconds_per_entry():
    out = np.zeros(64, np.int64)
    threads.run(_slow_items, (out, 20000), block=1, threads=1)  # compile, warm
    t = time.perf_counter()
    threads.run(_slow_items, (out, 20000), block=1, threads=1)
    return (time.perf_counter() - t) / 64


@pytest.mark.parametrize("nthreads", [1, 2, 3])
@pytest.mark.parametrize("block", [1, 5, 64, 1000])
def test_every_entry_is_done_once(nthreads, block):
    out = np.zeros(997, np.int64)
    threads.run(_slow_items, (out, 10), block=block, threads=nthreads)
    assert np.array_equal(out, np.ones(997, np.int64))


def test_short_runs_back_to_back_each_do_every_entry():
    # hundreds of short runs in a row on the persistent team (each a hand-over to its
    # threads and back), on two and three threads: each does every entry once
    for nthreads in (2, 3):
        out = np.zeros(301, np.int64)
        for i in range(400):
            threads.run(_slow_items, (out, 3), block=4, threads=nthreads)
            if i % 97 == 0:
                assert np.array_equal(out, np.full(301, i + 1, np.int64))
        assert np.array_equal(out, np.full(301, 400, np.int64))


def test_direct_run_in_the_calling_thread_does_every_entry():
    out = np.zeros(100, np.int64)
    threads.run(_slow_items, (out, 1), block=7, direct=True)
    assert np.array_equal(out, np.ones(100, np.int64))




def _runs_from_four_threads(n, runs, run):
    """Four Python threads at once, each calling ``run(out)`` ``runs`` times on an int64
    array of its own of ``n`` zeros; checks that none failed or hung, returns the arrays."""
    outs = [np.zeros(n, np.int64) for _ in range(4)]
    errors = []

    def one(out):
        try:
            for _ in range(runs):
                run(out)
        except BaseException as error:  # reported by the assertion below
            errors.append(error)

    workers = [threading.Thread(target=one, args=(out,)) for out in outs]
    for w in workers:
        w.start()
    for w in workers:
        w.join(timeout=120)
    assert not errors and not any(w.is_alive() for w in workers)
    return outs


def test_runs_started_from_several_threads_at_once_each_do_every_entry():
    # the persistent team takes one run at a time; the runs that find it busy go to the
    # pool: every run still does each of its entries once, none waits for another's end
    per = _seconds_per_entry()
    n = max(64, int(0.2 / per))  # about 0.2 s of work each on one thread
    outs = _runs_from_four_threads(n, 3, lambda out: threads.run(_slow_items, (out, 20000), block=1, threads=2))
    for out in outs:
        assert np.array_equal(out, np.full(n, 3, np.int64))


def test_cancel_stops_a_long_kernel_early():
    per = _seconds_per_entry()
    n = max(400, int(3.0 / per))  # about 3 s of work on one thread
    out = np.zeros(n, np.int64)
    timer = threading.Timer(0.3, threads.cancel)
    t0 = time.perf_counter()
    timer.start()
    with pytest.raises(threads.Cancelled):
        threads.run(_slow_items, (out, 20000), block=1, threads=2)
    elapsed = time.perf_counter() - t0
    timer.join()
    done = int(out.sum())
    assert 0 < done < n  # it started, and it stopped early
    assert out.max() == 1  # no entry twice
    assert elapsed < 0.3 + 1.0  # within a fraction of a second of the cancel
    time.sleep(0.2)
    assert int(out.sum()) == done  # the threads have stopped: nothing more is written


def test_ctrl_c_stops_the_threads_and_is_raised_again():
    per = _seconds_per_entry()
    n = max(400, int(3.0 / per))
    out = np.zeros(n, np.int64)
    timer = threading.Timer(0.3, _thread.interrupt_main)
    # a suite started in the background inherits SIGINT as ignored, and interrupt_main
    # then does nothing: Python's own handler for the length of the test
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        t0 = time.perf_counter()
        timer.start()
        with pytest.raises(KeyboardInterrupt):
            threads.run(_slow_items, (out, 20000), block=1, threads=2)
        elapsed = time.perf_counter() - t0
        timer.join()
    finally:
        signal.signal(signal.SIGINT, previous)
    done = int(out.sum())
    assert 0 < done < n and out.max() == 1
    assert elapsed < 0.3 + 1.0
    time.sleep(0.2)
    assert int(out.sum()) == done
    # the team still works after an interrupt
    out2 = np.zeros(50, np.int64)
    threads.run(_slow_items, (out2, 10), block=3)
    assert np.array_equal(out2, np.ones(50, np.int64))


def test_progress_is_monotone_and_ends_at_the_total():
    per = _seconds_per_entry()
    n = max(200, int(0.8 / per))  # about 0.8 s on one thread: several reports
    out = np.zeros(n, np.int64)
    calls = []
    with threads.progress_scope(lambda done, total: calls.append((time.perf_counter(), done, total))):
        threads.run(_slow_items, (out, 20000), block=4, threads=1)
    items = (n + 3) // 4
    assert len(calls) >= 3
    assert all(total == items for _, _, total in calls)
    dones = [d for _, d, _ in calls]
    assert dones == sorted(dones) and dones[-1] == items and dones[0] < items
    gaps = np.diff([t for t, _, _ in calls[:-1]])
    assert (gaps > 0.05).all()  # at most about ten a second
    # outside the scope: no reports
    calls.clear()
    threads.run(_slow_items, (out, 10), block=4, threads=1)
    assert calls == []


def test_progress_scope_follows_the_thread():
    calls = []
    other = []

    def elsewhere():
        out = np.zeros(10, np.int64)
        threads.run(_slow_items, (out, 1), block=1, threads=1)
        other.append(out.sum())

    with threads.progress_scope(lambda d, t: calls.append((d, t))):
        th = threading.Thread(target=elsewhere)
        th.start()
        th.join()
    assert other == [10] and calls == []


def test_a_kernel_error_reaches_the_caller():
    from numba.core.errors import TypingError

    threads.run(_slow_items, (np.zeros(3, np.int64), 1), block=1)  # compiled: the next call types in the threads
    with pytest.raises(TypingError):
        threads.run(_slow_items, (np.zeros(3, np.int64), "many"), block=1)
    out = np.zeros(8, np.int64)
    threads.run(_slow_items, (out, 1), block=1)  # and the team still works
    assert out.sum() == 8


@pytest.mark.skipif(not hasattr(__import__("os"), "fork"), reason="needs fork")
def test_a_forked_child_gets_a_team_of_its_own():
    import multiprocessing as mp

    out = np.zeros(10, np.int64)
    threads.run(_slow_items, (out, 1), block=1, threads=2)  # the parent's team exists
    ctx = mp.get_context("fork")
    q = ctx.Queue()

    def child(q):
        o = np.zeros(20, np.int64)
        threads.run(_slow_items, (o, 1), block=1, threads=2)
        q.put(int(o.sum()))

    p = ctx.Process(target=child, args=(q,))
    p.start()
    try:
        assert q.get(timeout=60) == 20
    finally:
        p.join(timeout=10)
        if p.is_alive():
            p.kill()


# --- per-frame runs on numba's pool -------------------------------------------------


def _counts_after(fn):
    before = threads.run_counts()
    fn()
    after = threads.run_counts()
    return {k: after[k] - before[k] for k in after}


@nb.njit(nogil=True)
def _frame_items(out, spin, ctl):
    """:func:`_slow_items` under a name of its own, so that these tests' records of past
    runs (which decide between the team and numba's pool) are theirs alone."""
    _slow_items(out, spin, ctl)


@nb.njit(nogil=True)
def _fresh_items(out, spin, ctl):
    """:func:`_slow_items` once more, for the one test that needs a kernel never run before."""
    _slow_items(out, spin, ctl)


def _require_spinning_layer():
    """Skip unless numba's threading layer is one the pool is used on (OpenMP or TBB: the
    machines this project targets have OpenMP; numba falls back to its workqueue layer
    where neither is installed, and then runs stay on the team, tested above)."""
    out = np.zeros(4, np.int64)
    for _ in range(2):
        threads.run(_frame_items, (out, 1), block=1, per_frame=True)
    if nb.threading_layer() not in ("omp", "tbb"):
        pytest.skip(f"numba's threading layer is {nb.threading_layer()}: per-frame runs stay on the team")


def test_on_numbas_workqueue_layer_per_frame_runs_stay_on_the_team():
    # numba's own workqueue layer (where neither OpenMP nor TBB is installed) wakes its
    # threads from sleep for every loop, slower than the team: after one launch there,
    # runs go back to the team, and still do every entry once
    import subprocess
    import sys

    script = """
import numpy as np, numba
from volrend._kernels import threads
from tests.test_kernels_threads import _frame_items
out = np.zeros(100, np.int64)
for _ in range(6):
    threads.run(_frame_items, (out, 5), block=3, per_frame=True)
print(numba.threading_layer(), threads.run_counts()["numba"], threads.run_counts()["team"], int(out.sum()))
"""
    import os

    env = dict(os.environ, NUMBA_THREADING_LAYER="workqueue")
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, env=env, timeout=300,
                          cwd=str(__import__("pathlib").Path(__file__).resolve().parents[1]))
    assert proc.returncode == 0, proc.stderr[-2000:]
    layer, pool, team, total = proc.stdout.split()
    assert layer == "workqueue"
    assert (int(pool), int(team), int(total)) == (1, 5, 600)  # one try on the pool, then the team


def test_the_first_per_frame_run_of_a_kernel_goes_to_the_team():
    _require_spinning_layer()
    out = np.zeros(100, np.int64)
    counts = _counts_after(lambda: threads.run(_fresh_items, (out, 5), block=3, per_frame=True))
    assert counts["team"] == 1 and counts["numba"] == 0  # nothing known of it yet
    counts = _counts_after(lambda: threads.run(_fresh_items, (out, 5), block=3, per_frame=True))
    assert counts["team"] == 0 and counts["numba"] == 1
    assert np.array_equal(out, np.full(100, 2, np.int64))


@pytest.mark.parametrize("nthreads", [1, 2, 3])
@pytest.mark.parametrize("block", [1, 7, 1000])
def test_a_short_per_frame_kernel_runs_on_numbas_pool_and_does_every_entry_once(nthreads, block):
    _require_spinning_layer()
    out = np.zeros(997, np.int64)
    threads.run(_frame_items, (out, 5), block=block, threads=nthreads, per_frame=True)  # known short now
    for i in range(2, 40):
        later = _counts_after(lambda: threads.run(_frame_items, (out, 5), block=block, threads=nthreads,
                                                  per_frame=True))
        assert later["numba"] == 1 and later["team"] == 0
        assert np.array_equal(out, np.full(997, i, np.int64))  # every entry once per run


def test_a_per_frame_run_on_arrays_grown_past_the_limit_stays_on_the_team():
    out = np.zeros(64, np.int64)
    threads.run(_frame_items, (out, 20000), block=1, threads=2, per_frame=True)
    t = time.perf_counter()
    threads.run(_frame_items, (out, 20000), block=1, threads=2, per_frame=True)
    seconds = time.perf_counter() - t
    # arrays so much larger that the last run, scaled up, predicts 4x the limit
    n = 64 * max(2, int(np.ceil(4 * threads.NATIVE_S / seconds)))
    big = np.zeros(n, np.int64)
    counts = _counts_after(lambda: threads.run(_frame_items, (big, 20000), block=1, threads=2, per_frame=True))
    assert counts["team"] == 1 and counts["numba"] == 0
    assert np.array_equal(big, np.ones(n, np.int64))
    # a run that is not per_frame never goes to the pool, however short
    small = np.zeros(10, np.int64)
    for _ in range(3):
        counts = _counts_after(lambda: threads.run(_frame_items, (small, 1), block=1))
        assert counts["team"] == 1 and counts["numba"] == 0


def test_cancel_stops_a_per_frame_run_on_numbas_pool():
    _require_spinning_layer()
    # the prediction knows the arrays' sizes, not the work per entry: a run predicted
    # short (a spin of 1 per entry before) that is long (20000) still goes to the pool,
    # and cancel() still stops it there within a work item
    per = _seconds_per_entry()
    n = max(400, int(3.0 / per))
    out = np.zeros(n, np.int64)
    threads.run(_frame_items, (out, 1), block=1, threads=2, per_frame=True)
    threads.run(_frame_items, (out, 1), block=1, threads=2, per_frame=True)
    out[:] = 0
    before = threads.run_counts()
    timer = threading.Timer(0.3, threads.cancel)
    t0 = time.perf_counter()
    timer.start()
    with pytest.raises(threads.Cancelled):
        threads.run(_frame_items, (out, 20000), block=1, threads=2, per_frame=True)
    elapsed = time.perf_counter() - t0
    timer.join()
    assert threads.run_counts()["numba"] == before["numba"] + 1
    done = int(out.sum())
    assert 0 < done < n and out.max() == 1
    assert elapsed < 0.3 + 1.0


def test_per_frame_runs_from_several_threads_at_once_each_do_every_entry():
    # one launch at a time on numba's pool: the others find it busy and go to the team
    # (or its overflow pool); every run does each of its entries once
    outs = _runs_from_four_threads(5000, 50, lambda out: threads.run(_frame_items, (out, 50), block=16, threads=2,
                                                                     per_frame=True))
    for out in outs:
        assert np.array_equal(out, np.full(5000, 50, np.int64))


@pytest.mark.skipif(not hasattr(__import__("os"), "fork"), reason="needs fork")
def test_a_forked_child_of_a_parent_that_used_numbas_pool_runs_on_its_own_team():
    _require_spinning_layer()
    # GNU OpenMP's threads do not survive a fork: the child must not launch on them
    import multiprocessing as mp

    out = np.zeros(10, np.int64)
    for _ in range(3):
        threads.run(_frame_items, (out, 1), block=1, threads=2, per_frame=True)
    assert threads.run_counts()["numba"] > 0
    ctx = mp.get_context("fork")
    q = ctx.Queue()

    def child(q):
        o = np.zeros(20, np.int64)
        before = threads.run_counts()
        for _ in range(3):
            threads.run(_frame_items, (o, 1), block=1, threads=2, per_frame=True)
        q.put((int(o.sum()), threads.run_counts()["numba"] - before["numba"]))

    p = ctx.Process(target=child, args=(q,))
    p.start()
    try:
        assert q.get(timeout=60) == (60, 0)
    finally:
        p.join(timeout=10)
        if p.is_alive():
            p.kill()


def test_frames_after_the_first_run_on_numbas_pool_and_give_the_same_image(ct_volume):
    _require_spinning_layer()
    from volrend import Renderer, Scene, orbit_camera
    from volrend_plugins.presets import CT_BONE

    def scene(azimuth):
        return Scene(CT_BONE.classification, orbit_camera(ct_volume, azimuth=azimuth, elevation=10.0),
                     shading=CT_BONE.shading, image_size=(256, 256))

    warm = Renderer(ct_volume)
    warm.render(scene(0.0))
    warm.render(scene(30.0))  # a first run that took long (page faults) goes to the team once more
    pooled = []
    counts = _counts_after(lambda: pooled.append(warm.render(scene(60.0))))
    # a new view: the rays, the ray bounds (cell projection, rasterization), the lighting
    # table and the shading run again, now on numba's pool
    assert counts["numba"] >= 5 and counts["team"] == 0
    fresh = Renderer(ct_volume).render(scene(60.0))  # a first frame's runs: the team's
    assert np.array_equal(pooled[0].rgba, fresh.rgba) and np.array_equal(pooled[0].depth, fresh.depth)
    assert np.array_equal(pooled[0].counts, fresh.counts)
