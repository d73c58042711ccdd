"""Batch throughput: a serial loop, a 1-worker and a 2-worker Dask LocalCluster on the same jobs.

The jobs are ``--studies`` copies of the bundled head CT (256 x 256 x 108, each its own
file, so every job reads and decodes its study and computes its gradients afresh, as
distinct studies would), each a ``--frames``-view ct-bone turntable at ``--size``.
Three ways run the same jobs, taking turns for ``--rounds`` rounds (the machine is
shared; the median round is reported):

* **serial**: ``volrend_app.batch.render_task`` called job after job in one new process
  (kernels warmed first, as for the workers), numba using every core;
* **1 worker**: a LocalCluster of one worker process using every core (numba threads);
* **2 workers**: two worker processes of cores/2 threads each.

For the clusters the timed span is from the first submit to the last result; the
cluster's start and the kernel warm-up (compiled once, then loaded on each worker) are
reported beside it.  The scheduler's overhead at 1 worker is its time over the serial
loop's, in wall-clock time and in CPU time (this process, which holds the client, the
scheduler and the nannies, plus the worker processes), the second being the steadier
on a shared machine.  It also times reading each input format of the head CT (for the scale plan).

    .venv/bin/python bench/bench_batch.py [--studies 6] [--frames 8] [--size 256] [--rounds 3] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path
from types import SimpleNamespace

REPO = Path(__file__).resolve().parents[1]
CT = REPO / "sample_data" / "ct_head.vti"
CT_DICOM = REPO / "sample_data" / "ct_head_dicom"


def make_jobs(folder: Path, studies: int, frames: int, size: int):
    from volrend_app.batch_jobs import load_jobs

    for i in range(studies):
        shutil.copyfile(CT, folder / f"study_{i:03d}.vti")
    jobs = folder / "jobs.toml"
    jobs.write_text(f'[defaults]\npreset = "ct-bone"\nframes = {frames}\nsize = [{size}, {size}]\n'
                    f'elevation = 10.0\noutput = "{{name}}/frame_{{frame:03d}}.png"\n'
                    + "".join(f'[[job]]\nname = "study_{i:03d}"\ninput = "study_{i:03d}.vti"\n' for i in range(studies)))
    return load_jobs(jobs)


def run_serial(jobs, out: Path, threads: int) -> dict:
    from volrend_app import batch

    batch._LOADED.clear()
    t = time.perf_counter()
    batch.warm_task(batch.warm_specs(jobs), threads)
    warm = time.perf_counter() - t
    t, cpu = time.perf_counter(), time.process_time()
    results = [batch.render_task(job, list(range(job.frames)), str(out), threads) for job in jobs]
    span, cpu = time.perf_counter() - t, time.process_time() - cpu
    batch._LOADED.clear()
    assert all(r["status"] == "done" for r in results), [r["error"] for r in results]
    return {"span_s": span, "cpu_s": cpu, "warm_s": warm, "start_s": 0.0, "results": results}


def run_serial_fresh(jobs_file: Path, out: Path, threads: int) -> dict:
    """:func:`run_serial` in a new process, as a user's loop would start (imports, kernels loaded from
    numba's cache, first-touch memory), the footing each cluster worker starts from."""
    import subprocess

    env = {**os.environ, "NUMBA_NUM_THREADS": str(threads)}
    r = subprocess.run([sys.executable, __file__, "--serial-child", str(jobs_file), str(out), str(threads)],
                       capture_output=True, text=True, env=env, check=True)
    return json.loads(r.stdout.strip().splitlines()[-1])


def _serial_child(jobs_file, out, threads) -> int:
    from volrend_app.batch_jobs import load_jobs

    m = run_serial(load_jobs(jobs_file), Path(out), int(threads))
    print(json.dumps(m))
    return 0


def _process_cpu() -> float:
    import psutil

    t = psutil.Process().cpu_times()
    return t.user + t.system


def run_cluster(jobs, out: Path, workers: int, threads: int) -> dict:
    from volrend_app import batch
    from volrend_app.batch_manifest import Manifest

    args = SimpleNamespace(scheduler=None, workers=workers, threads_per_worker=threads,
                           dashboard_address="127.0.0.1:0")
    t0 = time.perf_counter()
    with batch._cluster(args, len(jobs), lambda msg: None) as (client, numba_threads):
        start = time.perf_counter() - t0
        warm = batch._warm(client, jobs, numba_threads, lambda msg: None)
        tasks = batch.plan_tasks(jobs, workers)
        states = {job.name: batch._JobState(job, "", sum(1 for t in tasks if t[0] is job)) for job in jobs}
        rows = {}
        manifest = Manifest(out / "manifest.jsonl")
        worker_cpu = client.run(_process_cpu)
        t, cpu = time.perf_counter(), time.process_time()  # this process: client, scheduler and nannies
        batch._run_tasks(client, tasks, states, rows, manifest, numba_threads, str(out), True)
        span, cpu = time.perf_counter() - t, time.process_time() - cpu
        worker_cpu = sum(v - worker_cpu[k] for k, v in client.run(_process_cpu).items())
        manifest.close()
    assert all(r["status"] == "done" for r in rows.values()), [r["error"] for r in rows.values()]
    results = [r for s in states.values() for r in s.results]
    return {"span_s": span, "cpu_s": cpu + worker_cpu, "client_cpu_s": cpu, "warm_s": sum(warm.values()),
            "start_s": start, "results": results}


def time_readers() -> dict:
    from volrend.registry import load_volume

    out = {}
    for name, path in (("vti (LZMA)", CT), ("DICOM (RLE lossless, 108 files)", CT_DICOM)):
        load_volume(path)  # imports and page cache
        times = []
        for _ in range(3):
            t = time.perf_counter()
            vol, _ = load_volume(path)
            times.append(time.perf_counter() - t)
        size = path.stat().st_size if path.is_file() else sum(p.stat().st_size for p in path.iterdir())
        out[name] = {"seconds": statistics.median(times), "bytes": size, "voxels": int(vol.data.size)}
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--studies", type=int, default=6)
    p.add_argument("--frames", type=int, default=8)
    p.add_argument("--size", type=int, default=256)
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--json", default=None, help="write the measurements here")
    p.add_argument("--serial-child", nargs=3, help=argparse.SUPPRESS)
    a = p.parse_args(argv)
    if a.serial_child:
        return _serial_child(*a.serial_child)
    cores = len(os.sched_getaffinity(0))
    ways = {"serial": lambda jobs, out: run_serial_fresh(out.parent / "jobs.toml", out, cores),
            "1 worker": lambda jobs, out: run_cluster(jobs, out, 1, cores),
            "2 workers": lambda jobs, out: run_cluster(jobs, out, 2, max(1, cores // 2))}
    measured = {k: [] for k in ways}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        jobs = make_jobs(tmp, a.studies, a.frames, a.size)
        frames = sum(j.frames for j in jobs)
        for r in range(a.rounds):
            for name, fn in ways.items():
                out = tmp / f"out_{r}_{name.replace(' ', '_')}"
                out.mkdir()
                m = fn(jobs, out)
                m["fps"] = frames / m["span_s"]
                measured[name].append(m)
                print(f"round {r + 1} {name:9s}: {m['span_s']:6.2f} s = {m['fps']:5.2f} frames/s, "
                      f"CPU {m['cpu_s']:6.2f} s (cluster start {m['start_s']:.1f} s, warm-up {m['warm_s']:.1f} s)",
                      file=sys.stderr)
        readers = time_readers()
    summary = {}
    for name, ms in measured.items():
        spans = [m["span_s"] for m in ms]
        med = statistics.median(spans)
        res = [x for m in ms for x in m["results"]]
        summary[name] = {"span_s": spans, "median_span_s": med, "fps": frames / med,
                         "cpu_s": [m["cpu_s"] for m in ms], "median_cpu_s": statistics.median(m["cpu_s"] for m in ms),
                         "start_s": statistics.median(m["start_s"] for m in ms),
                         "warm_s": statistics.median(m["warm_s"] for m in ms),
                         "load_s_per_study": statistics.median(x["load_s"] for x in res),
                         "render_s_per_study": statistics.median(x["render_s"] for x in res),
                         "samples_per_study": statistics.median(x["samples"] for x in res)}
    serial = summary["serial"]["median_span_s"]
    overhead = [(m["span_s"] - s["span_s"]) / s["span_s"] for m, s in zip(measured["1 worker"], measured["serial"])]
    cpu_overhead = [(m["cpu_s"] - s["cpu_s"]) / s["cpu_s"] for m, s in zip(measured["1 worker"], measured["serial"])]
    report = {"cores": cores, "studies": a.studies, "frames_per_study": a.frames, "size": a.size,
              "rounds": a.rounds, "frames": frames, "ways": summary,
              "overhead_1_worker": {"per_round": overhead, "median": statistics.median(overhead),
                                    "of_medians": summary["1 worker"]["median_span_s"] / serial - 1.0,
                                    "cpu_per_round": cpu_overhead, "cpu_median": statistics.median(cpu_overhead)},
              "load_average": os.getloadavg(),
              "readers": readers}
    print(json.dumps(report, indent=2))
    if a.json:
        Path(a.json).write_text(json.dumps(report, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
