"""Ch. 2 and ch. 3 against VTK's CPU ray caster (issues 2 and 4): ``python bench/bench_vtk.py``.

A thin runner for ``volrend bench vtk``: renders the 12-view turntables of the head CT
and the density map with brute force, hierarchical enumeration and enumeration +
termination beside ``vtkFixedPointVolumeRayCastMapper`` in one process, prints the
tables of ``bench/RESULTS.md`` and writes ``bench/vtk_compare.json``.  Extra options
are passed on (e.g. ``--size 256x256 --views 6``).  ``volrend bench interactive`` times
the viewer's frames the same way.
"""

import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent

if __name__ == "__main__":
    from volrend_app.cli import main

    sys.exit(main(["bench", "vtk", "--output", str(HERE / "vtk_compare.json"), *sys.argv[1:]]))
