"""A plain (non-editable) install carries the sample data: load_ct_head, render and bench work from elsewhere."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import sysconfig
from pathlib import Path

import pytest

from conftest import REPO


@pytest.mark.slow
def test_wheel_installed_in_a_fresh_venv_has_the_sample_data(tmp_path):
    wheels = tmp_path / "wheels"
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w",
                    str(wheels), str(REPO)], check=True, capture_output=True, cwd=tmp_path)
    [wheel] = list(wheels.glob("volrend-*.whl"))
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True)
    py = venv / "bin" / "python"
    site = Path(subprocess.run([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                               check=True, capture_output=True, text=True).stdout.strip())
    # the dependencies (numpy, numba, vtk ...) come from this environment's site-packages as a plain path:
    # its editable-install hook (a .pth) is not run, so volrend itself comes only from the wheel
    (site / "deps_from_test_env.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    subprocess.run([str(py), "-m", "pip", "install", "-q", "--no-deps", "--no-index", str(wheel)], check=True,
                   capture_output=True)
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    env = {k: v for k, v in os.environ.items() if k not in ("VOLREND_SAMPLE_DATA", "PYTHONPATH")}
    env["PATH"] = f"{venv / 'bin'}:{env.get('PATH', '')}"

    def run(*cmd):
        return subprocess.run(list(cmd), check=True, capture_output=True, text=True, cwd=elsewhere, env=env)

    probe = run(str(py), "-c", "import json, volrend, volrend.data as d; v = d.load_ct_head(); "
                               "print(json.dumps([volrend.__file__, str(d.sample_data_dir()), list(v.dims), "
                               "v.modality, list(v.value_range)]))")
    module, folder, dims, modality, value_range = json.loads(probe.stdout)
    assert Path(module).is_relative_to(site) and Path(folder).is_relative_to(site)  # not the repository
    assert dims == [256, 256, 108] and modality == "CT" and value_range == [-1024.0, 2986.0]
    ct_path = run(str(py), "-m", "volrend.data", "ct-head").stdout.strip()
    assert Path(ct_path) == Path(folder) / "ct_head.vti"
    assert (Path(folder) / "ct_head_dicom" / "CT107.dcm").is_file() and (Path(folder) / "presets" / "ct-vessels.toml").is_file()
    volrend = str(venv / "bin" / "volrend")
    # a render and the benchmark against VTK from the wheel, both of the MIP, so that one
    # kernel compiles (the wheel's numba cache is its own); the compositing main job and the
    # compositing benchmark, with their stages and kernels, are tested in the repository
    run(volrend, "render", ct_path, "-o", "head.png", "--size", "24x24", "--preset", "ct-mip", "--quiet")
    assert (elsewhere / "head.png").stat().st_size > 0
    out = run(volrend, "bench", "vtk", "--blend", "mip", "--views", "1", "--passes", "1", "--size", "16x16",
              "--output", "b.json")
    assert "VTK/volrend" in out.stderr
    [mip] = json.loads((elsewhere / "b.json").read_text())["projections"]
    assert mip["blend"] == "mip" and mip["views"] == 1 and mip["vtk_ms"] > 0
