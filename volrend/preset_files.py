"""Preset files: transfer functions of one's own (volrend TOML/JSON, 3D Slicer ``.vp``
volume properties, ParaView color-map JSON) read into :class:`~volrend.registry.Preset`
objects, and :func:`resolve_preset`, which picks a preset by name, file or modality."""

from __future__ import annotations



from .errors import PresetError, SceneError
from .registry import Preset, default_preset_for, get_preset
from .scene import Light, Shading
from .transfer_function import TransferFunction

PRESET_KEYS = ("name", "description", "modality", "window", "opacity", "color", "gradient_opacity", "shading",
               "format")
SHADING_KEYS = ("ambient", "diffuse", "specular", "specular_power", "light_direction", "enabled")


def _read_document(path):
    import json
    import tomllib
    from pathlib import Path


    path = Path(path)
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise PresetError(f"{path}: cannot read the preset file ({exc.strerror or exc})") from None
    suffix = path.suffix.lower()
    try:
        if suffix == ".toml":
            return tomllib.loads(raw.decode("utf-8"))
        if suffix == ".json":
            return json.loads(raw.decode("utf-8"))
    except (tomllib.TOMLDecodeError, json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise PresetError(f"{path}: not valid {suffix[1:].upper()} ({exc}); fix the file") from None
    raise PresetError(f"{path}: preset files are .toml, .json (volrend or ParaView color map) or .vp (3D Slicer)")


def _shading_from(spec, path):

    if spec is None:
        return Shading(lights=(Light(direction=(-0.35, 0.45, 1.0)),))
    if not isinstance(spec, dict):
        raise PresetError(f"{path}: [shading] must be a table")
    bad = sorted(set(spec) - set(SHADING_KEYS))
    if bad:
        raise PresetError(f"{path}: unknown shading key(s) {', '.join(bad)}; valid: {', '.join(SHADING_KEYS)}")
    kw = {k: float(spec[k]) for k in ("ambient", "diffuse", "specular", "specular_power") if k in spec}
    if spec.get("enabled", True) is False:  # unshaded: ambient light only, full strength
        kw.update(ambient=1.0, diffuse=0.0, specular=0.0)
    light = Light(direction=tuple(float(v) for v in spec.get("light_direction", (-0.35, 0.45, 1.0))))
    return Shading(lights=(light,), **kw)


def preset_from_mapping(doc: dict, path, default_name: str):
    """A :class:`~volrend.registry.Preset` from a parsed volrend preset document.

    The document's keys (TOML or JSON)::

        name = "ct-vessels"                    # default: the file's stem
        description = "..."
        modality = "CT"                        # CT, MR, EM (density) or "" for any
        window = [300.0, 600.0]                # level, width the points were authored for
        opacity = [[-200, 0.0], [300, 0.4], [1200, 0.9]]          # value -> opacity
        color = [[-200, [0.8, 0.3, 0.2]], [1200, [1.0, 1.0, 0.9]]] # value -> r, g, b
        gradient_opacity = [[0, 0.2], [40, 1.0]]  # optional: |grad| per voxel -> factor
        [shading]                              # optional
        ambient = 0.15 ; diffuse = 0.75 ; specular = 0.2 ; specular_power = 20
        light_direction = [-0.35, 0.45, 1.0] ; enabled = true
    """

    bad = sorted(set(doc) - set(PRESET_KEYS))
    if bad:
        raise PresetError(f"{path}: unknown preset key(s) {', '.join(bad)}; valid: {', '.join(PRESET_KEYS)}")
    for key in ("opacity", "color"):
        if key not in doc:
            raise PresetError(f"{path}: needs {key} = [[value, ...], ...] control points")
    try:
        tf = TransferFunction(doc["opacity"], doc["color"], doc.get("gradient_opacity", ()),
                              window=doc.get("window"))
        shading = _shading_from(doc.get("shading"), path)
    except (SceneError, TypeError, ValueError) as exc:
        raise PresetError(f"{path}: {exc}") from None
    try:
        return Preset(name=str(doc.get("name") or default_name), classification=tf, shading=shading,
                      description=str(doc.get("description", "")), modality=str(doc.get("modality", "")))
    except PresetError as exc:
        raise PresetError(f"{path}: {exc}") from None


def from_slicer_vp(path, modality: str = ""):
    """A preset from a 3D Slicer volume-property file (``.vp``).

    The file has one value per line: interpolation type, shade flag, ambient, diffuse,
    specular, specular power, then three VTK piecewise/color function serialisations
    "N x0 y0 x1 y1 ..." (scalar opacity), "N x0 g0 ..." (gradient opacity) and
    "N x0 r0 g0 b0 ..." (color), N counting the numbers that follow.

    Parameters
    ----------
    path : str or Path
    modality : str, optional
        Slicer files do not state one; the caller may (``"CT"``, ``"MR"`` ...).

    Returns
    -------
    Preset
        Named after the file's stem; gradient magnitudes are taken as data units per
        reference voxel (Slicer's are per mm: the same for 1 mm voxels).
    """
    from pathlib import Path


    path = Path(path)
    try:
        lines = [ln.strip() for ln in path.read_text(encoding="utf-8").splitlines() if ln.strip()]
    except (OSError, UnicodeDecodeError) as exc:
        raise PresetError(f"{path}: cannot read the volume-property file ({exc})") from None
    if len(lines) < 9:
        raise PresetError(f"{path}: a 3D Slicer .vp file has 9 lines (interpolation, shade, ambient, diffuse, "
                          f"specular, power, opacity, gradient opacity, color); this one has {len(lines)}")
    try:
        shade = int(float(lines[1]))
        ambient, diffuse, specular, power = (float(v) for v in lines[2:6])
        funcs = []
        for k, width in ((6, 2), (7, 2), (8, 4)):
            nums = [float(v) for v in lines[k].split()]
            n = int(nums[0])
            if n != len(nums) - 1 or n % width:
                raise PresetError(f"{path}: line {k + 1} says {n} numbers follow, but {len(nums) - 1} do "
                                  f"(groups of {width} expected)")
            vals = nums[1:]
            funcs.append([vals[i:i + width] for i in range(0, n, width)])
    except ValueError as exc:
        raise PresetError(f"{path}: a line is not numbers ({exc})") from None
    op, gop, col = funcs
    try:
        tf = TransferFunction([(p[0], p[1]) for p in op], [(p[0], tuple(p[1:])) for p in col],
                              [(p[0], p[1]) for p in gop])
        shading = Shading(ambient=ambient, diffuse=diffuse, specular=specular, specular_power=max(power, 1.0),
                          lights=(Light(direction=(-0.35, 0.45, 1.0)),)) if shade else \
            Shading(ambient=1.0, diffuse=0.0, specular=0.0, lights=(Light(direction=(-0.35, 0.45, 1.0)),))
    except SceneError as exc:
        raise PresetError(f"{path}: {exc}") from None
    return Preset(name=path.stem, classification=tf, shading=shading, description=f"3D Slicer preset {path.name}",
                  modality=modality.upper())


def from_paraview_json(doc, path, modality: str = "", name: str | None = None):
    """A preset from a ParaView color-map JSON document (a list of maps, or one map).

    ``RGBPoints`` is ``[x0, r0, g0, b0, x1, ...]``; ``Points`` (optional) is ParaView's
    opacity serialisation ``[x0, a0, mid0, sharp0, ...]`` (midpoint/sharpness ignored:
    linear).  Without ``Points`` the opacity ramps linearly from 0 to 1 over the color
    range.  A file holding several maps takes the one called ``name`` (default the first).

    Returns
    -------
    Preset
    """

    maps = doc if isinstance(doc, list) else [doc]
    maps = [m for m in maps if isinstance(m, dict) and "RGBPoints" in m]
    if not maps:
        raise PresetError(f"{path}: no ParaView color map (an object with RGBPoints) in the file; "
                          "export one from ParaView's color map editor, or write a volrend preset")
    if name is not None:
        chosen = [m for m in maps if m.get("Name") == name]
        if not chosen:
            raise PresetError(f"{path}: no color map named {name!r}; the file has: "
                              f"{', '.join(str(m.get('Name')) for m in maps)}")
        cmap = chosen[0]
    else:
        cmap = maps[0]
    rgb = [float(v) for v in cmap["RGBPoints"]]
    if len(rgb) < 4 or len(rgb) % 4:
        raise PresetError(f"{path}: RGBPoints must be groups of x, r, g, b; got {len(rgb)} numbers")
    col = [(rgb[i], tuple(rgb[i + 1:i + 4])) for i in range(0, len(rgb), 4)]
    # ParaView allows repeated x (a hard step); nudge repeats apart so the points increase
    fixed = []
    for x, c in col:
        if fixed and x <= fixed[-1][0]:
            x = fixed[-1][0] + 1e-9 * max(1.0, abs(x))
        fixed.append((x, c))
    if "Points" in cmap:
        pts = [float(v) for v in cmap["Points"]]
        if len(pts) < 4 or len(pts) % 4:
            raise PresetError(f"{path}: Points must be groups of x, opacity, midpoint, sharpness")
        op = [(pts[i], pts[i + 1]) for i in range(0, len(pts), 4)]
    else:
        op = [(fixed[0][0], 0.0), (fixed[-1][0], 1.0)]
    try:
        tf = TransferFunction(op, fixed)
    except SceneError as exc:
        raise PresetError(f"{path}: {exc}") from None
    return Preset(name=str(cmap.get("Name") or "paraview"), classification=tf,
                  shading=Shading(lights=(Light(direction=(-0.35, 0.45, 1.0)),)),
                  description=f"ParaView color map {cmap.get('Name', '')}".strip(), modality=modality.upper())


def load_preset_file(path, modality: str = ""):
    """Read a preset file: volrend TOML/JSON, ParaView color-map JSON, or 3D Slicer ``.vp``.

    Parameters
    ----------
    path : str or Path
    modality : str, optional
        For formats that state none (``.vp``, ParaView): the modality to record.

    Returns
    -------
    Preset
        Its classification is a :class:`TransferFunction`.

    Raises
    ------
    PresetError
        One line naming the file and what is wrong with it.
    """
    from pathlib import Path


    path = Path(path)
    if not path.is_file():
        raise PresetError(f"{path}: no such preset file")
    if path.suffix.lower() == ".vp":
        return from_slicer_vp(path, modality)
    doc = _read_document(path)
    if isinstance(doc, list) or (isinstance(doc, dict) and "RGBPoints" in doc):
        return from_paraview_json(doc, path, modality)
    if not isinstance(doc, dict):
        raise PresetError(f"{path}: a preset file holds a table/object at the top level")
    return preset_from_mapping(doc, path, path.stem)


def resolve_preset(name: str | None = None, file=None, modality: str = ""):
    """A preset by name, from a preset file, or the default for ``modality``.

    Parameters
    ----------
    name : str, optional
        A registered preset's name.
    file : str or Path, optional
        A preset file (TOML/JSON, ParaView JSON, 3D Slicer ``.vp``); exclusive with ``name``.
    modality : str
        Used when neither is given (:func:`default_preset_for`), and recorded for
        formats that state none.

    Returns
    -------
    Preset or None
        None when nothing was named and no preset fits the modality.
    """
    if name is not None and file is not None:
        raise PresetError("give either a preset name or a preset file, not both")
    if file is not None:
        return load_preset_file(file, modality="")
    if name is not None:
        return get_preset(name)
    return default_preset_for(modality)
