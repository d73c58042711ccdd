"""Real data on skewed grids, rendered: look at them.

* The bundled head CT's own slices written as a gantry-tilted DICOM series (each slice
  shifted 1.5 mm * tan 20° along its columns per slice): the reader keeps the tilted
  slice axis (a skewed Volume, no resampling), so the head renders sheared, as the
  scanner recorded it.
* The bundled 1jzv electron-density map with its cell's beta set to 110° (a monoclinic
  cell): the map renders as the parallelogram slab of that cell.

Usage: ``python bench/skewed_examples.py OUT_FOLDER``; writes the inputs and
``skewed_examples.png`` (straight CT, tilted CT, the map, the monoclinic map).
"""

from __future__ import annotations

import gzip
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np


def main(out: Path) -> None:
    import mrcfile
    from PIL import Image

    from volrend import data
    from volrend_plugins.readers.dicom_writer import write_series

    out.mkdir(parents=True, exist_ok=True)
    ct = data.load_ct_head()
    stored = (np.rint(ct.data).astype(np.int32) + 1024).clip(0, 65535).astype(np.uint16)
    dz = ct.spacing[2]
    shift = dz * np.tan(np.radians(20.0))
    pixel_spacing = (ct.spacing[1], ct.spacing[0])
    write_series(out / "ct_straight", stored, pixel_spacing=pixel_spacing, slice_spacing=dz, intercept=-1024.0)
    write_series(out / "ct_tilted", stored, pixel_spacing=pixel_spacing, intercept=-1024.0,
                 positions=[(0.0, k * shift, k * dz) for k in range(stored.shape[0])])
    with gzip.open(data.sample_path("1jzv.ccp4.gz")) as src, open(out / "1jzv.ccp4", "wb") as dst:
        shutil.copyfileobj(src, dst)
    shutil.copy(out / "1jzv.ccp4", out / "1jzv_monoclinic.ccp4")
    with mrcfile.open(out / "1jzv_monoclinic.ccp4", mode="r+") as mrc:
        mrc.header.cellb = (90.0, 110.0, 90.0)
    jobs = [("ct_straight", ["--preset", "ct-bone", "--azimuth", "90"]),
            ("ct_tilted", ["--preset", "ct-bone", "--azimuth", "90"]),
            ("1jzv.ccp4", []), ("1jzv_monoclinic.ccp4", [])]
    tiles = []
    for name, extra in jobs:
        png = out / (Path(name).stem + ".png")
        subprocess.run(["volrend", "render", str(out / name), "-o", str(png), "--size", "256x256", "--quiet", *extra],
                       check=True)
        subprocess.run(["volrend", "info", str(out / name)], check=True)
        tiles.append(Image.open(png).convert("RGB"))
    sheet = Image.new("RGB", (256 * len(tiles), 256))
    for i, tile in enumerate(tiles):
        sheet.paste(tile, (256 * i, 0))
    sheet.save(out / "skewed_examples.png")


if __name__ == "__main__":
    main(Path(sys.argv[1] if len(sys.argv) > 1 else "skewed_examples"))
