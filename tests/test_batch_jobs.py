"""volrend batch without a cluster: job files, validation, the manifest, planning, one task in-process."""

import json
import os
import shutil
import sys

import numpy as np
import pytest
from PIL import Image

from volrend_app import batch
from volrend_app.batch_jobs import JobFileError, jobs_from_tree, load_jobs, load_preset_file, scan_dicom_tree
from volrend_app.batch_manifest import Manifest, file_sha256, param_hash
from volrend_app.cli import main

from conftest import REPO
from phantoms import sphere_phantom

DICOM = REPO / "sample_data" / "ct_head_dicom"


@pytest.fixture
def ball(tmp_path):
    data = sphere_phantom(16, value=1000.0).data.copy()
    data[2:5, 3:7, 10:14] = 1500.0  # off the axis, so turntable frames differ
    path = tmp_path / "ball.npy"
    np.save(path, data)
    return path


TOML = """
[defaults]
size = [24, 20]
preset = "ct-bone"
output = "{name}/f{frame:02d}.png"

[[job]]
name = "a"
input = "ball.npy"
frames = 3

[[job]]
name = "b"
input = "ball.npy"
views = [[0, 0], [90, 10]]
level = 900.0
width = 300.0
"""


def test_toml_json_csv_give_the_same_jobs(tmp_path, ball):
    (tmp_path / "jobs.toml").write_text(TOML)
    (tmp_path / "jobs.json").write_text(json.dumps({
        "defaults": {"size": [24, 20], "preset": "ct-bone", "output": "{name}/f{frame:02d}.png"},
        "jobs": [{"name": "a", "input": "ball.npy", "frames": 3},
                 {"name": "b", "input": "ball.npy", "views": [[0, 0], [90, 10]], "level": 900, "width": 300}]}))
    (tmp_path / "jobs.csv").write_text(
        "name,input,frames,views,level,width,size,preset,output\n"
        "a,ball.npy,3,,,,24x20,ct-bone,{name}/f{frame:02d}.png\n"
        "\n"
        "b,ball.npy,,0:0;90:10,900,300,24x20,ct-bone,{name}/f{frame:02d}.png\n")
    specs = [[(j.name, j.spec()) for j in load_jobs(tmp_path / f"jobs.{ext}")] for ext in ("toml", "json", "csv")]
    assert specs[0] == specs[1] == specs[2]
    a, b = load_jobs(tmp_path / "jobs.toml")
    assert a.views == ((0.0, 0.0), (120.0, 0.0), (240.0, 0.0)) and a.size == (24, 20)
    assert b.views == ((0.0, 0.0), (90.0, 10.0)) and (b.level, b.width) == (900.0, 300.0)
    assert [p.name for p in a.output_paths(tmp_path)] == ["f00.png", "f01.png", "f02.png"]
    assert a.output_paths(tmp_path)[0] == tmp_path / "a" / "f00.png"


BAD_TOML = """[defaults]
size = [16, 16]

[[job]]
name = "good"
input = "ball.npy"

[[job]]
name = "nofile"
input = "missing.npy"

[[job]]
input = "ball.npy"
name = "badpreset"
preset = "no-such-preset"

[[job]]
name = "oneforall"
input = "ball.npy"
frames = 4
output = "{name}.png"

[[job]]
name = "typo"
input = "ball.npy"
azimut = 10

[[job]]
name = "good"
input = "ball.npy"
output = "other/{name}.png"
"""


def test_every_bad_toml_job_is_listed_with_line_and_reason(tmp_path, ball, capsys):
    jobs = tmp_path / "jobs.toml"
    jobs.write_text(BAD_TOML)
    with pytest.raises(JobFileError) as err:
        load_jobs(jobs)
    lines = err.value.lines()
    assert len(lines) == 5
    assert lines[0].startswith(f"{jobs}:8: job[1] (nofile): input 'missing.npy' does not exist")
    assert lines[1].startswith(f"{jobs}:12: job[2] (badpreset): unknown preset 'no-such-preset'; valid: ")
    assert lines[2].startswith(f"{jobs}:17: job[3] (oneforall): output '{{name}}.png' names one file for 4 frames")
    assert lines[3].startswith(f"{jobs}:23: job[4] (typo): unknown key 'azimut'")
    assert lines[4].startswith(f"{jobs}:28: job[5]: name 'good' is also the name of the job at {jobs}:4: job[0]")
    out = tmp_path / "never"
    assert main(["batch", str(jobs), "--out", str(out)]) == 2
    err_lines = capsys.readouterr().err.strip().splitlines()
    assert len(err_lines) == 6 and all(line.startswith("volrend: error: ") for line in err_lines)
    assert err_lines[-1] == "volrend: error: 5 bad jobs; nothing was run"
    assert not out.exists()  # nothing ran, nothing was created


def test_csv_lines_and_json_indices_are_named(tmp_path, ball):
    csv_path = tmp_path / "jobs.csv"
    csv_path.write_text("name,input,size,epsilon\nok,ball.npy,16x16,0.05\nbig,ball.npy,99999x4,\n"
                        "eps,ball.npy,16x16,1.5\nshort,ball.npy\n")
    with pytest.raises(JobFileError) as err:
        load_jobs(csv_path)
    assert [w for w, _ in err.value.problems] == [f"{csv_path}:3 (big)", f"{csv_path}:4 (eps)", f"{csv_path}:5"]
    assert "size must be between" in err.value.problems[0][1]
    assert "epsilon must be in [0, 1)" in err.value.problems[1][1]
    assert "2 cells for 4 columns" in err.value.problems[2][1]
    js = tmp_path / "jobs.json"
    js.write_text(json.dumps([{"input": "ball.npy"}, {"input": "ball.npy", "name": "x", "frames": 0}, "text"]))
    with pytest.raises(JobFileError) as err:
        load_jobs(js)
    assert [w for w, _ in err.value.problems] == [f"{js}: jobs[1] (x)", f"{js}: jobs[2]"]
    assert "frames must be at least 1" in err.value.problems[0][1]


def test_inputs_no_reader_takes_are_caught_before_running(tmp_path, ball):
    (tmp_path / "notes.txt").write_text("not a volume")
    jobs = tmp_path / "jobs.toml"
    jobs.write_text('[[job]]\nname="txt"\ninput="notes.txt"\n'
                    '[[job]]\nname="npydims"\ninput="ball.npy"\ndims=[16, 16, 16]\n'
                    '[[job]]\nname="forced"\ninput="ball.npy"\nreader="nosuch"\n')
    with pytest.raises(JobFileError) as err:
        load_jobs(jobs)
    reasons = [r for _, r in err.value.problems]
    assert "no reader recognises this file" in reasons[0]
    assert reasons[1].startswith("reader 'numpy' does not take dims")
    assert reasons[2].startswith("unknown reader 'nosuch'")


def test_output_clash_and_unknown_field(tmp_path, ball):
    jobs = tmp_path / "jobs.toml"
    jobs.write_text('[[job]]\nname="a"\ninput="ball.npy"\noutput="same.png"\n'
                    '[[job]]\nname="b"\ninput="ball.npy"\noutput="same.png"\n'
                    '[[job]]\nname="c"\ninput="ball.npy"\noutput="{nmae}.png"\n')
    with pytest.raises(JobFileError) as err:
        load_jobs(jobs)
    reasons = [r for _, r in err.value.problems]
    assert any("unknown field {nmae}" in r for r in reasons)
    assert any("is also written by the job at" in r and "same.png" in r for r in reasons)


def test_preset_file_builds_the_classification(tmp_path, ball):
    # the batch reads preset files exactly as --preset-file does
    pf = load_preset_file(REPO / "sample_data" / "batch" / "soft_bone.toml")
    assert [v for v, _ in pf.classification.opacity_points] == [-200.0, 40.0, 250.0, 700.0, 3100.0]
    assert pf.classification.window == (400.0, 1600.0) and pf.shading.specular_power == 24.0
    assert pf.modality == "CT"
    bad = tmp_path / "bad.toml"
    bad.write_text('opacity = [[0, 0], [1, 1]]\ncolor = [[0, [1, 1, 1]]]\n[shading]\nshiny = 3\n')
    with pytest.raises(ValueError, match="shiny"):
        load_preset_file(bad)


def test_the_sample_jobs_file_is_valid(capsys):
    assert main(["batch", str(REPO / "sample_data" / "batch" / "jobs.toml"), "--check"]) == 0
    out = capsys.readouterr().out.strip().splitlines()
    assert [line.split("\t")[0] for line in out] == ["ct-head-bone", "ct-head-skin", "ct-head-views", "mr-head",
                                                    "density-1jzv"]


def _copy_series(src, dst, uid, number, count=None):
    """Copy a DICOM series under a new Series Instance UID and number."""
    import pydicom

    dst.mkdir(parents=True, exist_ok=True)
    for f in sorted(src.iterdir())[:count]:
        ds = pydicom.dcmread(f)
        ds.SeriesInstanceUID = uid
        ds.SeriesNumber = number
        ds.save_as(dst / f"s{number}_{f.name}")


def test_dicom_tree_gives_one_job_per_series(tmp_path):
    tree = tmp_path / "tree"
    shutil.copytree(DICOM, tree / "p1" / "ct")
    _copy_series(DICOM, tree / "p2" / "mixed", "1.2.826.0.1.3680043.8.498.1", 7, count=6)
    _copy_series(DICOM, tree / "p2" / "mixed", "1.2.826.0.1.3680043.8.498.2", 8, count=5)
    (tree / "p2" / "notes.txt").write_text("not DICOM")
    found = scan_dicom_tree(tree)
    assert [(s["files"], s["number"]) for s in found][1:] == [(6, 7), (5, 8)]
    assert found[0]["files"] == 108 and found[0]["folder"] == tree / "p1" / "ct"
    jobs = jobs_from_tree([str(tree)], {"frames": 2, "size": (16, 16)})
    assert [j.name for j in jobs] == ["p1_ct", "p2_mixed_s7", "p2_mixed_s8"]
    assert jobs[1].reader_options["series"] == "1.2.826.0.1.3680043.8.498.1"
    assert all(j.frames == 2 for j in jobs)
    globbed = jobs_from_tree([str(tree / "p1" / "*")])
    assert [j.name for j in globbed] == ["ct"]


def test_plan_tasks_and_cluster_size(tmp_path, ball):
    (tmp_path / "jobs.toml").write_text(TOML)
    a, b = load_jobs(tmp_path / "jobs.toml")
    tasks = batch.plan_tasks([a, b], workers=1)
    assert [(t[0].name, t[1]) for t in tasks] == [("a", [0, 1, 2]), ("b", [0, 1])]
    tasks = batch.plan_tasks([a, b], workers=2)  # fewer jobs than 2 x workers: frame ranges
    assert [(t[0].name, t[1]) for t in tasks] == [("a", [0, 1]), ("a", [2]), ("b", [0, 1])]
    assert sorted(i for t in batch.plan_tasks([a], 8) for i in t[1]) == [0, 1, 2]
    gib = 1 << 30
    assert batch.local_cluster_size(cores=16, memory=64 * gib) == (16, 1)
    assert batch.local_cluster_size(cores=16, memory=16 * gib) == (4, 4)  # one worker per 4 GiB
    assert batch.local_cluster_size(cores=16, memory=64 * gib, tasks=3) == (3, 5)
    assert batch.local_cluster_size(cores=16, memory=64 * gib, threads=4) == (4, 4)
    assert batch.local_cluster_size(cores=16, memory=64 * gib, per_worker=11 * gib) == (5, 3)  # CT angiograms
    info = {"workers": {"tcp://a:1": {"host": "a", "nthreads": 1}, "tcp://a:2": {"host": "a", "nthreads": 1},
                        "tcp://b:1": {"host": "b", "nthreads": 2}}}
    assert batch.threads_by_worker(info, {"tcp://a:1": 8, "tcp://a:2": 8, "tcp://b:1": 8}) == \
        {"tcp://a:1": 4, "tcp://a:2": 4, "tcp://b:1": 4}


def test_render_task_writes_hashed_outputs_and_fails_alone(tmp_path, ball):
    (tmp_path / "jobs.toml").write_text(TOML)
    (tmp_path / "broken.npy").write_bytes(b"\x93NUMPY garbage")
    (tmp_path / "jobs2.toml").write_text('[[job]]\nname="broken"\ninput="broken.npy"\nsize=[8, 8]\n')
    a, b = load_jobs(tmp_path / "jobs.toml")
    out = tmp_path / "out"
    res = batch.render_task(b, [0, 1], str(out), threads=1)
    assert res["status"] == "done" and res["error"] == "" and res["frames"] == 2
    assert res["rays"] == 2 * 24 * 20 and res["samples"] > 0
    paths = b.output_paths(out)
    assert [o["path"] for o in res["outputs"]] == [str(p) for p in paths]
    assert all(o["sha256"] == file_sha256(p) for o, p in zip(res["outputs"], paths))
    # the same frame as `volrend render` draws it
    ref = tmp_path / "ref.png"
    assert main(["render", str(ball), "-o", str(ref), "--size", "24x20", "--preset", "ct-bone", "--level", "900",
                 "--width", "300", "--azimuth", "90", "--elevation", "10", "--quiet"]) == 0
    assert np.array_equal(np.asarray(Image.open(ref)), np.asarray(Image.open(paths[1])))
    assert not np.array_equal(np.asarray(Image.open(paths[0])), np.asarray(Image.open(paths[1])))
    (broken,) = load_jobs(tmp_path / "jobs2.toml")
    res = batch.render_task(broken, [0], str(out), threads=1)
    assert res["status"] == "failed" and "broken.npy" in res["error"] and res["outputs"] == []
    assert not broken.output_paths(out)[0].exists()


def test_manifest_skips_only_intact_unchanged_jobs(tmp_path, ball):
    (tmp_path / "jobs.toml").write_text(TOML)
    a, b = load_jobs(tmp_path / "jobs.toml")
    out = tmp_path / "out"
    res = batch.render_task(a, [0, 1, 2], str(out), threads=1)
    from volrend.registry import get_preset

    h = param_hash(a, get_preset("ct-bone"))
    m = Manifest(out / "m.jsonl")
    m.record({"job": "a", "params": h, "status": "done", "outputs": res["outputs"]})
    m.close()
    with open(out / "m.jsonl", "a") as fh:
        fh.write('{"job": "b", "params": "tor')  # a line torn by a crash
    m = Manifest(out / "m.jsonl")
    assert m.is_done("a", h) and not m.is_done("b", h)
    assert not m.is_done("a", param_hash(b, get_preset("ct-bone")))  # other parameters
    os.utime(ball, ns=(1, 1))  # the input changed (as far as the fingerprint sees)
    assert param_hash(a, get_preset("ct-bone")) != h
    p = a.output_paths(out)[1]
    data = bytearray(p.read_bytes())
    data[-20] ^= 0xFF
    p.write_bytes(bytes(data))
    assert not m.is_done("a", h)  # an output no longer matches its hash
    p.unlink()
    assert not m.is_done("a", h)


def test_temp_files_of_interrupted_writes_are_removed(tmp_path):
    final = tmp_path / "a" / "frame_001.png"
    final.parent.mkdir()
    stale = final.parent / ".frame_001.k2j_x9qa.png"
    other = final.parent / ".frame_0010.abcdefgh.png"
    for p in (stale, other):
        p.write_bytes(b"partial")
    assert batch.remove_temp_files([final]) == [stale]
    assert other.exists() and not stale.exists()


def test_batch_options_errors(tmp_path, ball, capsys):
    assert main(["batch"]) == 2
    assert "batch needs JOBS" in capsys.readouterr().err
    (tmp_path / "jobs.toml").write_text(TOML)
    assert main(["batch", str(tmp_path / "jobs.toml"), str(tmp_path)]) == 2
    assert "not both" in capsys.readouterr().err
    assert main(["batch", str(tmp_path / "nope.toml")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("volrend: error: ") and "jobs file not found" in err


if __name__ == "__main__":
    sys.exit(pytest.main([__file__, "-q"]))


def test_a_job_whose_step_would_take_too_many_samples_per_ray_fails_alone(tmp_path, ball):
    # the worker checks the step against the volume it loaded (a step of 1e-9 would run
    # for days): the job fails with the CLI's one-line reason, before any frame
    (tmp_path / "tiny.toml").write_text(f'[[job]]\nname="tiny"\ninput="{ball}"\nsize=[8, 8]\nstep=1e-9\n')
    (job,) = load_jobs(tmp_path / "tiny.toml")
    out = tmp_path / "out"
    res = batch.render_task(job, [0], str(out), threads=1)
    assert res["status"] == "failed" and res["frames"] == 0 and res["outputs"] == []
    assert "step 1e-09 would take" in res["error"] and "samples per ray" in res["error"]


def test_an_mp4_job_of_odd_size_is_refused_with_its_line(tmp_path, ball):
    jobs = tmp_path / "jobs.toml"
    jobs.write_text('[[job]]\nname = "turn"\ninput = "ball.npy"\nframes = 4\nsize = [51, 40]\n'
                    'output = "{name}.mp4"\n')
    with pytest.raises(JobFileError) as err:
        load_jobs(jobs)
    [line] = err.value.lines()
    assert "MP4 video needs an even width and height, got 51x40" in line and line.startswith(f"{jobs}:")
