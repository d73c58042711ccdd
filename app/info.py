"""``volrend info INPUT [--json]``: what a reader made of a file.

Prints the reader used, dimensions (x, y, z), spacing (mm, or Å for electron density),
origin, direction, value range, units, modality, series description and default
window.  Reader warnings (skipped files, resampled slices) are printed to stderr as
``volrend: warning: ...`` lines.
"""

from __future__ import annotations

import json


def add_parser(sub):
    """Add the ``info`` subcommand to the argparse subparsers ``sub``."""
    p = sub.add_parser("info", help="show what was read: reader, geometry, values, window")
    from volrend_app.cli import _add_input_options

    _add_input_options(p)
    p.add_argument("--json", action="store_true", help="machine-readable output")
    return p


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
    frames = record.get("frames")
    if frames and frames["count"] > 1:
        unit = f" {frames['unit']}" if frames["unit"] else ""
        labels = ", ".join(f"{f['index']}: {f['label']:g}{unit}" if isinstance(f["label"], (int, float))
                           else f"{f['index']}: {f['label']}" for f in frames["list"])
        lines.append(f"frames:      {frames['count']} along {frames['axis']} ({labels}); showing {frames['shown']}")
    presets = record.get("presets")
    if presets:
        lines.append(f"presets:     default {presets['default'] or '- (histogram)'}; fitting: "
                     f"{', '.join(presets['fitting']) or '-'}")
    return "\n".join(lines)


def describe_series(series, frame: int = 0) -> dict:
    """The ``frames`` record of a 4-D input (``--json``), also for a one-frame input.

    Returns
    -------
    dict
        ``count``; ``axis`` (``"b-value"``, ``"echo time"``, ``"time"`` ...); ``unit`` of the
        labels; ``shown`` (the frame the rest of the record describes); ``list`` of
        ``{index, label, range, ...}`` per frame.
    """
    return {"count": len(series), "axis": series.axis, "unit": series.unit, "shown": int(frame),
            "list": series.describe()}


def describe_presets(volume) -> dict:
    """``{"default": name or None, "fitting": [names]}``: the presets for the volume's modality."""
    from volrend.registry import default_preset_for, presets_for_modality

    default = default_preset_for(volume.modality)
    return {"default": default.name if default else None, "fitting": presets_for_modality(volume.modality)}


def run(args) -> int:
    """Run ``volrend info``; returns the exit status (errors propagate to ``main``)."""
    import sys
    import warnings

    from volrend.errors import ReaderError, VolumeError
    from volrend.registry import load_series
    from volrend_app import dicomweb
    from volrend_app.cli import CLIError, _input_options

    if dicomweb.wants_dicomweb(args):  # a series in an archive: one volume
        volume, spec = dicomweb.load_from_args(args)
        record = describe(volume, spec)
        record["presets"] = describe_presets(volume)
        print(json.dumps(record, indent=2, ensure_ascii=False) if args.json else format_text(record))
        return 0
    if args.input is None:
        raise CLIError("give an INPUT volume, or --dicomweb URL --study UID --series UID")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        series, spec = load_series(args.input, reader=args.reader, **_input_options(args))
    for w in caught:
        print(f"volrend: warning: {w.message}", file=sys.stderr)
    frame = args.frame or 0
    try:
        volume = series.frame(frame)
    except VolumeError as exc:
        raise ReaderError(f"{args.input}: {exc}") from None
    record = describe(volume, spec)
    record["frames"] = describe_series(series, frame)
    record["presets"] = describe_presets(volume)
    if args.json:
        print(json.dumps(record, indent=2, ensure_ascii=False))
    else:
        print(format_text(record))
    return 0
