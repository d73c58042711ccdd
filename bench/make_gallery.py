"""Render the README's picture: ``python bench/make_gallery.py`` writes bench/gallery.png.

Four 320x320 panels, each rendered by volrend from the bundled sample data: the CT
head with semi-transparent skin over bone (thesis fig. 2.9), the bone with a region
of interest peeled away and the cut capped (figs. 2.13-2.14), the electron-density
map's nested isovalue contours (fig. 2.8), and the MR head.
"""

from pathlib import Path

import numpy as np

from volrend import data
from volrend.camera import orbit_camera
from volrend.output import write_image
from volrend.registry import get_preset
from volrend import Renderer
from volrend.scene import RegionOfInterest, Sampling, Scene

SIZE = (320, 320)


def panel(volume, preset, roi=None, **orbit):
    p = get_preset(preset)
    scene = Scene(p.classification, orbit_camera(volume, **orbit), shading=p.shading, image_size=SIZE,
                  sampling=Sampling(step=0.5, epsilon=0.02), roi=roi)
    return Renderer(volume).render(scene).to_uint8()


def main():
    ct = data.load_ct_head()
    c = ct.center
    cut = RegionOfInterest(box_min=(c[0] - 200, c[1] - 200, c[2] - 10), box_max=(c[0] + 10, c[1] + 200, c[2] + 200),
                           scale=0.0, transition=3.0, cap=True)
    panels = [
        panel(ct, "ct-skin-bone", azimuth=25, elevation=10),
        panel(ct, "ct-skin-bone", roi=cut, azimuth=-35, elevation=15),
        panel(data.load_electron_density(), "em-contours", azimuth=30, elevation=20),
        # the MR study stores the head lying on its side: z runs left-right, -y up
        panel(data.load_mr_head(), "mr-head", view_direction=(0, 0, 1), view_up=(0, -1, 0), azimuth=-35),
    ]
    out = Path(__file__).resolve().parent / "gallery.png"
    write_image(out, np.concatenate(panels, axis=1))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
