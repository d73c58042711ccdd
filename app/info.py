"""``volrend info INPUT [--json]``: what a reader made of a file.

Prints the reader used, dimensions (x, y, z), spacing (mm, or Å for electron density),
origin, direction, the index → world affine (and whether the grid is skewed, with the
angles between its axes), value range, units, modality, series description and default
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
        world space); ``affine`` 4x4 as rows (index (i, j, k, 1) → world, in
        ``length_unit``); ``grid`` ``"orthogonal"`` or ``"skewed"``; ``axis_angles``
        [alpha, beta, gamma] in degrees (between j and k, i and k, i and j);
        ``range`` [min, max] in ``units``; ``units``; ``modality``;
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
        "affine": [[float(v) for v in row] for row in volume.index_to_world_matrix()],
        "grid": "skewed" if volume.skewed else "orthogonal",
        "axis_angles": [float(v) for v in volume.axis_angles],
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


def _grid_text(record: dict) -> str:
    if record["grid"] != "skewed":
        return "orthogonal"
    alpha, beta, gamma = record["axis_angles"]
    return f"skewed (axis angles alpha {alpha:.4g}, beta {beta:.4g}, gamma {gamma:.4g} degrees)"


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
        "affine:      " + "\n             ".join(_fmt(row, 6) for row in record["affine"][:3])
        + f"  (index -> world {u})",
        "grid:        " + _grid_text(record),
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
    from volrend.errors import ReaderError, VolumeError
    from volrend_app import dicomweb
    from volrend_app.inputs import load_input_series

    if dicomweb.wants_dicomweb(args):  # a series in an archive: one volume
        volume, spec = dicomweb.load_from_args(args)
        record = describe(volume, spec)
        record["presets"] = describe_presets(volume)
        print(json.dumps(record, indent=2, ensure_ascii=False) if args.json else format_text(record))
        return 0
    series, spec = load_input_series(args)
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
