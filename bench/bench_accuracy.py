"""Accuracy versus time (issue 8): ``python bench/bench_accuracy.py [options]``.

A thin runner for ``volrend bench accuracy`` that writes the plot to
``bench/accuracy.png`` and the tables into the "Accuracy versus time (issue 8)"
section of ``bench/RESULTS.md``; any option of ``volrend bench`` may be added
(e.g. ``--size 256x256 --repeats 3``).
"""

import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent

if __name__ == "__main__":
    from volrend_app.cli import main

    sys.exit(main(["bench", "accuracy", "--plot", str(HERE / "accuracy.png"),
                   "--results", str(HERE / "RESULTS.md"), *sys.argv[1:]]))
