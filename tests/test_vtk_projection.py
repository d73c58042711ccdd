"""Intensity projections against VTK's CPU ray caster (tier 3): MIP and MinIP of the CT
head with ``vtkFixedPointVolumeRayCastMapper``'s maximum/minimum intensity blend modes,
the same camera, sample distance and trilinear interpolation.

The bound: after windowing (gray, full scale 1), the mean absolute difference over the
pixels either renderer shows is below 0.04 and 95 % of those pixels differ by less than
0.15 (measured at 128²: MIP mean 0.022-0.031, 95th percentile 0.10-0.13; MinIP mean
0.006, 95th percentile 0.02-0.07).  The two do not sample at the same points (VTK steps from each ray's entry into the
box, volrend on a lattice fixed to the camera; VTK quantises the scalars to 16 bits), so
single pixels at the skull's edges differ more.  VTK's fixed-point mapper has no average
mode, so the average is checked against the mean of the samples in test_projection.py.
The VTK side needs an EGL window, hence the subprocess.
"""

import textwrap

import pytest

from conftest import SAMPLE_CT, run_vtk_script

SCRIPT = textwrap.dedent("""
    import json, sys
    import numpy as np
    from volrend.registry import load_volume
    from volrend_app.bench_projection import WINDOWS, image_agreement
    from volrend import Renderer, Scene, orbit_camera
    from volrend.scene import RegionBoundaries, Tissue
    from volrend_app.vtkref import FixedPointReference

    vol, _ = load_volume(sys.argv[1])
    size = (128, 128)
    out = []
    for blend in ("mip", "minip"):
        level, width = WINDOWS[blend]
        cls = RegionBoundaries((Tissue(level - width / 2, 0.0), Tissue(level + width / 2, 1.0)), window=(level, width))
        ref = FixedPointReference(vol, size, min(vol.spacing))
        ref.set_projection(blend, (level, width))
        r = Renderer(vol)
        for az, el in [(0, 0), (70, 15), (200, -20)]:
            cam = orbit_camera(vol, azimuth=az, elevation=el)
            ours = r.render(Scene(cls, cam, image_size=size, blend=blend)).rgba[..., 0]
            theirs = ref.render(cam)[0][..., 0].astype(np.float64) / 255.0
            a = image_agreement(ours, theirs)
            shown = (ours > 0) | (theirs > 0)
            a["p95"] = float(np.percentile(np.abs(ours - theirs)[shown], 95))
            a.update(blend=blend, azimuth=az)
            out.append(a)
    print(json.dumps(out))
""")


@pytest.mark.gl
def test_mip_and_minip_agree_with_vtk_fixed_point_mapper():
    results = run_vtk_script(SCRIPT, SAMPLE_CT)
    assert len(results) == 6
    for res in results:
        assert res["pixels"] > 3000, res  # the head fills a good part of the image
        assert res["mean"] < 0.04, res
        assert res["p95"] < 0.15, res


def test_the_average_is_timed_without_a_vtk_ratio(ct_volume):
    # VTK's fixed-point mapper has no average blend mode: the benchmark times volrend's
    # average (cell skipping and brute force alike, nothing to skip) and reports no ratio,
    # rather than one against a mapper that renders nothing
    from volrend_app.bench_projection import compare

    res = compare(ct_volume, "average", size=(24, 20), views=2, passes=1)
    assert res["vtk_ms"] is None and res["ratio"] is None and res["agreement"] is None
    assert res["volrend_ms"] > 0 and res["samples_per_frame"] == res["brute_samples_per_frame"] > 0
