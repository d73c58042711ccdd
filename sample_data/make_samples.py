"""Regenerate the sample data in this folder from the project's ``shared/data`` files.

Run from the repository root::

    .venv/bin/python sample_data/make_samples.py [SHARED_DATA_FOLDER]

Writes

* ``ct_head_dicom/``: the head CT (``cranium_ct_256x256x108_int16le.raw.gz``) as a
  108-file CT Image Storage series, RLE Lossless, with the real pixels stored as
  ``HU + 1024`` (Rescale Intercept -1024) and the geometry of ``ct_head.vti``:
  Image Orientation (Patient) ``(-1, 0, 0, 0, -1, 0)``, slice ``k`` at ``(0, 0, 1.5 k)``
  mm, Pixel Spacing 0.957 x 0.957 mm, Window Center/Width 40/400.
* ``mr_head_128x128x84_u8.raw.gz`` and ``1jzv.ccp4.gz``: byte-for-byte copies.

The UIDs are derived from fixed seeds, so a rerun writes the same files.
"""

from __future__ import annotations

import gzip
import shutil
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent


def main(shared: Path) -> None:
    sys.path.insert(0, str(HERE.parent / "tests"))  # the DICOM writer is a test helper, not an installed module
    from dicom_writer import write_series

    raw = np.frombuffer(gzip.open(shared / "cranium_ct_256x256x108_int16le.raw.gz").read(), "<i2")
    hu = raw.reshape(108, 256, 256)
    out = HERE / "ct_head_dicom"
    if out.exists():
        shutil.rmtree(out)
    write_series(out, (hu.astype(np.int32) + 1024).astype(np.uint16), pixel_spacing=(0.957, 0.957),
                 slice_spacing=1.5, orientation=(-1, 0, 0, 0, -1, 0), origin=(0, 0, 0), modality="CT",
                 slope=1.0, intercept=-1024.0, window=(40.0, 400.0),
                 series_description="Head CT (ProMED CT 0051), volrend sample", rle=True,
                 filenames=[f"CT{k:03d}.dcm" for k in range(108)], uid_seed="volrend-sample-ct-head",
                 slice_thickness=1.5)
    shutil.copyfile(shared / "mrbrain_small_128x128x84_u8.raw.gz", HERE / "mr_head_128x128x84_u8.raw.gz")
    shutil.copyfile(shared / "1jzv.ccp4.gz", HERE / "1jzv.ccp4.gz")


if __name__ == "__main__":
    main(Path(sys.argv[1]) if len(sys.argv) > 1 else HERE.parent.parent / "shared" / "data")
