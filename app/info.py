"""``volrend info INPUT [--json]``: what a reader made of a file.

Prints the reader used, dimensions (x, y, z), spacing (mm, or Å for electron density),
origin, direction, value range, units, modality, series description and default
window.  Reader warnings (skipped files, resampled slices) are printed to stderr as
``volrend: warning: ...`` lines.  The arguments are defined in
:func:`volrend_app.arguments.add_info_parser`.
"""

from __future__ import annotations

import json


def length_unit(volume) -> str:
    """``"Å"`` for electron-density maps (modality EM), else ``"mm"``."""
    return "Å" if volume.modality == "EM" else "mm"


def describe(volume, spec) -> dict:
    """The ``--json`` record of a volume.

    Parameters
    ----------
    volume : Volume
    spec : ReaderSpec
        The reader that produced it.

    Returns
    -------
    dict
        ``reader``; ``dims`` [x, y, z]; ``spacing`` [x, y, z] and ``origin`` [x, y, z] in
        ``length_unit``; ``direction`` 3x3 as rows (its columns are the i, j, k axes in
        world space); ``range`` [min, max] in ``units``; ``units``; ``modality``;
        ``window`` [level, width] or null; ``description``; ``name``;
        ``length_unit``.
    """
    lo, hi = volume.value_range
    return {
        "reader": spec.name,
        "dims": [int(v) for v in volume.dims],
        "spacing": [float(v) for v in volume.spacing],
        "origin": [float(v) for v in volume.origin],
        "direction": [[float(v) for v in row] for row in volume.direction],
        "range": [lo, hi],
        "units": volume.units,
        "modality": volume.modality,
        "window": [float(v) for v in volume.default_window] if volume.default_window else None,
        "description": getattr(volume, "description", ""),
        "name": volume.name,
        "length_unit": length_unit(volume),
    }


def _fmt(values, digits=6) -> str:
    return "(" + ", ".join(f"{v:.{digits}g}" for v in values) + ")"


def format_text(record: dict) -> str:
    """The human-readable form of a :func:`describe` record."""
    u = record["length_unit"]
    units = record["units"] or "no unit"
    d = record["direction"]
    window = record["window"]
    lines = [
        f"reader:      {record['reader']}",
        f"name:        {record['name']}",
        f"description: {record['description'] or '-'}",
        f"modality:    {record['modality'] or '-'}",
        "dims:        {} x {} x {} (x, y, z)".format(*record["dims"]),
        f"spacing:     {_fmt(record['spacing'])} {u}",
        f"origin:      {_fmt(record['origin'])} {u}",
        "direction:   " + "\n             ".join(_fmt(row, 4) for row in d) + "  (columns: i, j, k axes)",
        f"range:       {record['range'][0]:.6g} .. {record['range'][1]:.6g} {units}",
        f"units:       {record['units'] or '-'}",
        "window:      " + (f"level {window[0]:.6g}, width {window[1]:.6g}" if window else "-"),
    ]
    return "\n".join(lines)


def run(args) -> int:
    """Run ``volrend info``; returns the exit status (errors propagate to ``main``)."""
    from volrend_app.inputs import load_input

    volume, spec = load_input(args)
    record = describe(volume, spec)
    if args.json:
        print(json.dumps(record, indent=2, ensure_ascii=False))
    else:
        print(format_text(record))
    return 0
