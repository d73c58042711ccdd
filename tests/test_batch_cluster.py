"""volrend batch on real Dask clusters: a LocalCluster, and a `dask scheduler` with two `dask worker`
processes on 127.0.0.1 (started here and stopped after), a worker killed mid-batch, and Ctrl-C.

Each test runs the ``volrend`` command as a user would, in a subprocess.
"""

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from conftest import SAMPLE_CT
from phantoms import sphere_phantom

BIN = Path(sys.executable).parent
VOLREND = str(BIN / "volrend")
DASK = str(BIN / "dask")


def _results(out):
    with open(out / "results.csv", newline="") as fh:
        return {row["job"]: row for row in csv.DictReader(fh)}


def _batch(*args, timeout=300, **kw):
    return subprocess.run([VOLREND, "batch", *map(str, args), "--dashboard-address", "127.0.0.1:0"],
                          capture_output=True, text=True, timeout=timeout, **kw)


@pytest.fixture
def ball_jobs(tmp_path):
    data = sphere_phantom(16, value=1000.0).data.copy()
    data[2:5, 3:7, 10:14] = 1500.0
    np.save(tmp_path / "ball.npy", data)
    (tmp_path / "broken.npy").write_bytes(b"\x93NUMPY this is not an array")
    jobs = tmp_path / "jobs.toml"
    jobs.write_text("""
[defaults]
size = [24, 24]
preset = "ct-bone"
frames = 3

[[job]]
name = "a"
input = "ball.npy"

[[job]]
name = "b"
input = "ball.npy"
level = 900.0

[[job]]
name = "broken"
input = "broken.npy"

[[job]]
name = "anim"
input = "ball.npy"
output = "{name}.gif"
""")
    return jobs


def test_local_cluster_runs_resumes_and_fails_one_job_only(tmp_path, ball_jobs):
    out = tmp_path / "out"
    r = _batch(ball_jobs, "--out", out, "--workers", "2", "--quiet")
    assert r.returncode == 1, r.stderr  # one job failed
    rows = _results(out)
    assert {k: v["status"] for k, v in rows.items()} == {"a": "done", "b": "done", "broken": "failed", "anim": "done"}
    assert "broken.npy" in rows["broken"]["error"] and rows["broken"]["outputs"] == ""
    assert "volrend: job broken failed: " in r.stderr and "Traceback" not in r.stderr
    for name in ("a", "b", "anim"):
        row = rows[name]
        assert int(row["frames"]) == 3 and int(row["samples"]) > 0 and float(row["wall_s"]) > 0
        assert int(row["rays"]) == 3 * 24 * 24 and row["workers"].startswith("tcp://127.0.0.1:")
    frames_a = [np.asarray(Image.open(out / "a" / f"frame_{i:03d}.png")) for i in range(3)]
    with Image.open(out / "anim.gif") as gif:
        assert gif.n_frames == 3
    assert not np.array_equal(frames_a[0], np.asarray(Image.open(out / "b" / "frame_000.png")))  # level moved
    # the frames are those `volrend render` draws
    ref = tmp_path / "ref.png"
    subprocess.run([VOLREND, "render", str(tmp_path / "ball.npy"), "-o", str(ref), "--size", "24x24", "--preset",
                    "ct-bone", "--azimuth", "120", "--quiet"], check=True, timeout=300)
    assert np.array_equal(np.asarray(Image.open(ref)), frames_a[1])
    manifest = [json.loads(line) for line in (out / "volrend-batch-manifest.jsonl").read_text().splitlines()]
    assert {m["job"]: m["status"] for m in manifest} == {"a": "done", "b": "done", "broken": "failed", "anim": "done"}
    assert json.loads((out / "results.json").read_text())[0]["job"] == "a"

    # rerun: done jobs are skipped, untouched; the failed one is tried again
    mtimes = {p: p.stat().st_mtime_ns for p in out.rglob("*.png")}
    r = _batch(ball_jobs, "--out", out, "--workers", "1", "--quiet")
    assert r.returncode == 1
    assert {k: v["status"] for k, v in _results(out).items()} == \
        {"a": "skipped", "b": "skipped", "broken": "failed", "anim": "skipped"}
    assert {p: p.stat().st_mtime_ns for p in out.rglob("*.png")} == mtimes

    # an output that no longer matches the manifest's hash: that job only is redone
    (out / "b" / "frame_002.png").write_bytes(b"not the picture")
    ball_jobs.write_text(ball_jobs.read_text().replace('input = "broken.npy"', 'input = "ball.npy"'))
    r = _batch(ball_jobs, "--out", out, "--workers", "1", "--quiet")
    assert r.returncode == 0, r.stderr
    rows = _results(out)
    assert {k: v["status"] for k, v in rows.items()} == {"a": "skipped", "b": "done", "broken": "done",
                                                        "anim": "skipped"}
    Image.open(out / "b" / "frame_002.png").load()
    assert (out / "a" / "frame_000.png").stat().st_mtime_ns == mtimes[out / "a" / "frame_000.png"]

    r = _batch(ball_jobs, "--out", out, "--workers", "1", "--force", "--quiet")
    assert r.returncode == 0 and {v["status"] for v in _results(out).values()} == {"done"}
    assert not [p for p in out.rglob(".*")]


# --------------------------------------------------------------------------- an existing cluster
class DaskCluster:
    """A `dask scheduler` and `dask worker` processes on 127.0.0.1, each in its own process group."""

    def __init__(self, folder: Path, workers: int = 2):
        self.folder = folder
        self.file = folder / "scheduler.json"
        self.procs = {}
        env = {**os.environ, "NUMBA_NUM_THREADS": "1"}
        self.procs["scheduler"] = subprocess.Popen(
            [DASK, "scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard", "--scheduler-file",
             str(self.file)], stdout=subprocess.DEVNULL, stderr=open(folder / "scheduler.log", "w"),
            start_new_session=True, env=env)
        for i in range(workers):
            name = f"w{i + 1}"
            self.procs[name] = subprocess.Popen(
                [DASK, "worker", "--scheduler-file", str(self.file), "--host", "127.0.0.1", "--nthreads", "1",
                 "--no-dashboard", "--name", name, "--death-timeout", "60"],
                stdout=subprocess.DEVNULL, stderr=open(folder / f"{name}.log", "w"), start_new_session=True, env=env)
        from distributed import Client

        deadline = time.time() + 120
        while not self.file.exists():
            assert time.time() < deadline, "the scheduler did not start"
            time.sleep(0.2)
        self.address = json.loads(self.file.read_text())["address"]
        self.client = Client(self.address, timeout="60s")
        self.client.wait_for_workers(workers, timeout=120)
        self.workers = {w["name"]: a for a, w in self.client.scheduler_info()["workers"].items()}

    def kill(self, name):
        os.killpg(self.procs[name].pid, signal.SIGKILL)
        self.procs[name].wait(timeout=30)

    def stop(self):
        self.client.close()
        for proc in self.procs.values():
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGTERM)
        for proc in self.procs.values():
            try:
                proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait(timeout=20)


@pytest.fixture
def dask_cluster(tmp_path):
    cluster = DaskCluster(tmp_path)
    yield cluster
    cluster.stop()


def test_submits_to_an_existing_scheduler(tmp_path, ball_jobs, dask_cluster):
    ball_jobs.write_text(ball_jobs.read_text().replace('input = "broken.npy"', 'input = "ball.npy"'))
    out = tmp_path / "out"
    r = _batch(ball_jobs, "--out", out, "--scheduler", dask_cluster.address)
    assert r.returncode == 0, r.stderr
    assert f"scheduler {dask_cluster.address}, 2 worker(s)" in r.stderr
    rows = _results(out)
    assert {v["status"] for v in rows.values()} == {"done"} and len(rows) == 4
    used = {w for v in rows.values() for w in v["workers"].split(";")}
    assert used <= set(dask_cluster.workers.values())
    assert len(list(out.rglob("*.png"))) == 9 and (out / "anim.gif").exists()


def test_a_killed_worker_s_job_is_retried(tmp_path, dask_cluster):
    jobs = tmp_path / "jobs.toml"
    jobs.write_text('[defaults]\nsize = [64, 64]\nframes = 4\npreset = "ct-bone"\n' + "".join(
        f'[[job]]\nname = "j{i}"\ninput = "{SAMPLE_CT}"\nlevel = {300 + 50 * i}\n' for i in range(6)))
    out = tmp_path / "out"
    proc = subprocess.Popen([VOLREND, "batch", str(jobs), "--out", str(out), "--scheduler", dask_cluster.address,
                             "--quiet"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        client = dask_cluster.client
        deadline = time.time() + 240
        busy = None
        while busy is None:  # a render task running on a worker, after the warm-up
            assert proc.poll() is None and time.time() < deadline, proc.stderr.read() if proc.poll() else "timeout"
            processing = client.processing()
            for name, addr in dask_cluster.workers.items():
                keys = [k for k in processing.get(addr, ()) if str(k).startswith("render-")]
                if keys:
                    busy = (name, addr, str(keys[0]))
                    break
            time.sleep(0.1)
        name, addr, key = busy
        dask_cluster.kill(name)
        stdout, stderr = proc.communicate(timeout=300)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, stderr
    rows = _results(out)
    assert {v["status"] for v in rows.values()} == {"done"} and len(rows) == 6
    job = key.split("-")[1]
    survivor = next(a for n, a in dask_cluster.workers.items() if n != name)
    assert rows[job]["workers"] == survivor  # the killed worker's task was rerun on the other one
    for i in range(6):
        for f in range(4):
            Image.open(out / f"j{i}" / f"frame_{f:03d}.png").load()
    assert not [p for p in out.rglob(".*")]


def test_ctrl_c_leaves_no_partial_files_and_a_rerun_finishes(tmp_path):
    jobs = tmp_path / "jobs.csv"
    jobs.write_text("name,input,level,frames,size,preset\n" + "".join(
        f"j{i},{SAMPLE_CT},{300 + 50 * i},6,96x96,ct-bone\n" for i in range(6)))
    out = tmp_path / "out"
    def default_sigint():  # a suite started in the background (`pytest &`) passes SIGINT on as ignored
        signal.signal(signal.SIGINT, signal.SIG_DFL)

    proc = subprocess.Popen([VOLREND, "batch", str(jobs), "--out", str(out), "--workers", "2", "--quiet",
                             "--dashboard-address", "127.0.0.1:0"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, start_new_session=True, preexec_fn=default_sigint)
    try:
        deadline = time.time() + 240
        while not list(out.glob("j*/*.png")):
            assert proc.poll() is None and time.time() < deadline
            time.sleep(0.02)
        os.killpg(proc.pid, signal.SIGINT)  # what a terminal's Ctrl-C does: the whole process group
        stdout, stderr = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 130, stderr
    assert stderr.strip().splitlines()[-1] == "volrend: interrupted" and "Traceback" not in stderr
    assert not [p for p in out.rglob(".*")]  # no temporary file of an interrupted write
    for p in out.rglob("*.png"):
        Image.open(p).load()  # every picture there is whole
    rows = _results(out)
    assert len(rows) == 6 and "cancelled" in {v["status"] for v in rows.values()}
    r = _batch(jobs, "--out", out, "--workers", "2", "--quiet")
    assert r.returncode == 0, r.stderr
    assert {v["status"] for v in _results(out).values()} <= {"done", "skipped"}
    assert len(list(out.rglob("*.png"))) == 36
