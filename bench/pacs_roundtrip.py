"""Time the PACS round trip on the bundled CT series: archive → volume → views → archive.

    python bench/pacs_roundtrip.py [--frames 24] [--size 256] [--repeats 3]

Starts a throw-away Orthanc (tests/orthanc.py: Debian's orthanc + orthanc-dicomweb on
loopback), uploads ``sample_data/ct_head_dicom`` (108 RLE slices), then measures, as the
median of ``--repeats`` runs each: the folder read (pydicom, RLE decode) against the
WADO-RS retrieval plus the in-memory build of the same volume; the turntable render;
building the Secondary Capture instances; STOW-RS of them; QIDO-RS of the study.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests"))


def _median_ms(fn, repeats):
    times, out = [], None
    for _ in range(repeats):
        t = time.perf_counter()
        out = fn()
        times.append(1e3 * (time.perf_counter() - t))
    return statistics.median(times), out


def main(argv=None) -> int:
    import orthanc as orthanc_helper

    from volrend.camera import orbit_camera
    from volrend.registry import get_preset
    from volrend import Renderer
    from volrend.scene import Scene
    from volrend_app import dicomweb
    from volrend_app.dicom_output import RenderedView, secondary_captures
    from volrend_plugins.readers.dicom import load_dicom

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--frames", type=int, default=24)
    p.add_argument("--size", type=int, default=256)
    p.add_argument("--repeats", type=int, default=3)
    a = p.parse_args(argv)
    folder = REPO / "sample_data" / "ct_head_dicom"
    with tempfile.TemporaryDirectory() as work, orthanc_helper.Orthanc(work) as server:
        for f in sorted(folder.glob("*.dcm")):
            server.upload(f)
        (rec,) = dicomweb.find_series(server.dicomweb, modality="CT")
        rows = []
        ms, vol = _median_ms(lambda: load_dicom(folder), a.repeats)
        rows.append(("folder read (pydicom, 108 RLE slices)", ms))
        ms, web = _median_ms(lambda: dicomweb.load_url(rec.url), a.repeats)
        rows.append(("WADO-RS retrieve + in-memory build", ms))
        preset = get_preset("ct-bone")
        classification = preset.classification_for()
        renderer = Renderer(web)
        angles = [360.0 * i / a.frames for i in range(a.frames)]
        cams = [orbit_camera(web, azimuth=az) for az in angles]
        renderer.render(Scene(classification, cams[0], shading=preset.shading, image_size=(a.size, a.size)))  # compile

        def render_all():
            return [renderer.render(Scene(classification, c, shading=preset.shading,
                                          image_size=(a.size, a.size))).to_uint8() for c in cams]

        ms, frames = _median_ms(render_all, a.repeats)
        rows.append((f"render {a.frames} views {a.size}x{a.size} ct-bone", ms))
        views = [RenderedView(preset.name, classification.window, "composite", az, 0.0, c, web.units)
                 for az, c in zip(angles, cams)]
        ms, datasets = _median_ms(lambda: secondary_captures(frames, views, web.source), a.repeats)
        rows.append((f"build {a.frames} SC instances (highdicom)", ms))
        ms, _ = _median_ms(lambda: dicomweb.store(server.dicomweb, secondary_captures(frames, views, web.source)),
                           a.repeats)
        rows.append((f"STOW-RS {a.frames} instances (incl. building them)", ms))
        ms, found = _median_ms(lambda: dicomweb.find_series(server.dicomweb, study=rec.study_uid), a.repeats)
        rows.append((f"QIDO-RS study + its {len(found)} series", ms))
    print("| step | median ms |\n|---|---:|")
    for name, ms in rows:
        print(f"| {name} | {ms:.1f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
