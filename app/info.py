"""``volrend info INPUT [--json]``: what a reader made of a file."""

from __future__ import annotations

import json


def add_parser(sub):
    p = sub.add_parser("info", help="show what was read: reader, geometry, values, window")
    from volrend_app.cli import _add_input_options

    _add_input_options(p)
    p.add_argument("--json", action="store_true", help="machine-readable output")
    return p


def describe(volume, spec) -> dict:
    """The ``--json`` record of a volume."""
    lo, hi = volume.value_range
    return {
        "reader": spec.name,
        "dims": list(volume.dims),
        "spacing": list(volume.spacing),
        "origin": list(volume.origin),
        "direction": [list(map(float, row)) for row in volume.direction],
        "range": [lo, hi],
        "units": volume.units,
        "modality": volume.modality,
        "window": list(volume.default_window) if volume.default_window else None,
        "name": volume.name,
    }


def run(args) -> int:
    from volrend_app.cli import load_input

    volume, spec = load_input(args)
    record = describe(volume, spec)
    if args.json:
        print(json.dumps(record, indent=2))
        return 0
    for key, value in record.items():
        print(f"{key:>10}: {value}")
    return 0
