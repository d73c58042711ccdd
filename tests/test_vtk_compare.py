"""Geometry against VTK's own CPU ray caster (tier 3).

VTK needs an OpenGL (EGL) window even for its CPU mapper, and a missing GL library
kills the process rather than raising, so the VTK side runs in a subprocess.
"""

import textwrap


import pytest

from conftest import SAMPLE_CT, run_vtk_script

pytestmark = pytest.mark.gl

SCRIPT = textwrap.dedent("""
    import json, sys
    import numpy as np
    from volrend.registry import load_volume, get_preset
    from volrend.camera import orbit_camera
    from volrend import Renderer
    from volrend.scene import Scene, Sampling
    from volrend_app.vtkref import FixedPointReference

    vol, _ = load_volume(sys.argv[1])
    preset = get_preset("ct-bone")
    r = Renderer(vol)
    size = (160, 160)
    results = []
    ref = None
    for az, el in [(0, 0), (90, 20), (215, -35)]:
        cam = orbit_camera(vol, azimuth=az, elevation=el)
        scene = Scene(preset.classification, cam, shading=preset.shading, image_size=size,
                      sampling=Sampling(step=1.0, epsilon=0.0))
        img = r.render(scene)
        if ref is None:
            # VTK renders volrend's own opacity volume: same opacity, same geometry
            alpha = r.prepare(scene).inputs.alpha[1:-1, 1:-1, 1:-1]
            ref = FixedPointReference(vol, size, r.reference_spacing, scalars=alpha)
            ref.set_opacity_identity(r.reference_spacing)
        vtk_rgba, _ = ref.render(cam)
        # silhouette: accumulated opacity at least 0.2 (thin semi-transparent structures
        # such as the CT's head rest sit near any threshold; 0.2 keeps them stable)
        ours = img.rgba[..., 3] >= 0.2
        theirs = vtk_rgba[..., 0] >= 0.2 * 255
        iou = float((ours & theirs).sum() / max(1, (ours | theirs).sum()))
        results.append({"azimuth": az, "elevation": el, "iou": iou, "ours": int(ours.sum()),
                        "vtk": int(theirs.sum())})
    print(json.dumps(results))
""")


def test_silhouette_matches_vtk_fixed_point_mapper():
    results = run_vtk_script(SCRIPT, SAMPLE_CT)
    assert len(results) == 3
    for res in results:
        assert res["ours"] > 2000, res  # the skull covers a good part of the image
        assert res["iou"] >= 0.95, res
