"""Plugin registry: readers and presets come from entry points, also from outside packages."""

from __future__ import annotations

import re
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from volrend.errors import PresetError, ReaderError
from volrend.registry import available_presets, available_readers, find_reader, get_preset, load_volume
from volrend.scene import IsovalueContours, RegionBoundaries

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture
def dummy_distribution(tmp_path, monkeypatch):
    """A tiny installed distribution (a .dist-info folder on sys.path) adding reader ``dummy``."""
    (tmp_path / "volrend_dummy_reader.py").write_text(textwrap.dedent('''
        import numpy as np
        from volrend.registry import ReaderSpec
        from volrend.volume import Volume

        def load(path, scale=1.0):
            n = int(path.read_text().strip())
            return Volume(np.full((n, n, n), float(scale)), spacing=(2.0, 2.0, 2.0), name=path.name)

        def sniff(path):
            return path.is_file() and path.read_bytes()[:6] == b"DUMMY:"

        READER = ReaderSpec(name="dummy", load=load, patterns=("*.dummy",), options=("scale",),
                            description="test reader from an outside distribution")
        SNIFFER = ReaderSpec(name="dummy-sniffed", load=lambda p: load(p.with_suffix(".dummy")), sniff=sniff)
    '''))
    info = tmp_path / "volrend_dummy_reader-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: volrend-dummy-reader\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text(
        "[volrend.readers]\n"
        "dummy = volrend_dummy_reader:READER\n"
        "dummy-sniffed = volrend_dummy_reader:SNIFFER\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    yield tmp_path
    sys.modules.pop("volrend_dummy_reader", None)


def test_outside_distribution_adds_a_reader(dummy_distribution):
    readers = available_readers()
    assert {"dummy", "dummy-sniffed", "dicom", "mrc", "raw", "numpy", "vtk"} <= set(readers)
    f = dummy_distribution / "cube.dummy"
    f.write_text("3")
    vol, spec = load_volume(f, scale=5.0)
    assert spec.name == "dummy" and vol.dims == (3, 3, 3) and vol.spacing == (2.0, 2.0, 2.0)
    assert np.all(vol.data == 5.0)
    with pytest.raises(ReaderError, match="reader 'dummy' does not take option\\(s\\) dims; it takes: scale"):
        load_volume(f, dims=(1, 2, 3))


def test_outside_reader_found_by_sniffing(dummy_distribution):
    (dummy_distribution / "mystery.dummy").write_text("2")
    g = dummy_distribution / "mystery.bin"
    g.write_bytes(b"DUMMY: payload")
    assert find_reader(g).name == "dummy-sniffed"
    vol, spec = load_volume(g)
    assert spec.name == "dummy-sniffed" and vol.dims == (2, 2, 2)


def test_without_the_distribution_the_reader_is_unknown(tmp_path):
    f = tmp_path / "cube.dummy"
    f.write_text("3")
    assert "dummy" not in available_readers()
    with pytest.raises(ReaderError, match="no reader recognises this file"):
        load_volume(f)


def test_core_never_imports_plugins():
    code = ("import sys, volrend, volrend.registry, volrend.data, volrend.renderer, volrend.volume;"
            "volrend.registry.available_readers(); volrend.registry.available_presets();"
            "print(sorted(m for m in sys.modules if m.startswith('volrend_plugins.readers.') and m.count('.') == 2"
            " and m.split('.')[-1] in ('dicom', 'mrc_reader', 'raw_reader')))")
    # Loading the entry points imports the plugins; importing the core modules alone must not.
    only_core = subprocess.run([sys.executable, "-c",
                                "import sys, volrend, volrend.registry, volrend.data, volrend.renderer;"
                                "print(any(m.startswith('volrend_plugins') for m in sys.modules))"],
                               capture_output=True, text=True, cwd=REPO, check=True)
    assert only_core.stdout.strip() == "False"
    through_entry_points = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO,
                                          check=True)
    assert "dicom" in through_entry_points.stdout
    pattern = re.compile(r"^\s*(from|import)\s+volrend_(plugins|app)\b|import_module\(\s*['\"]volrend_(plugins|app)",
                         re.M)
    for path in (REPO / "volrend").rglob("*.py"):
        assert not pattern.search(path.read_text()), f"{path} imports a plugin or the app"


def test_builtin_presets_registered():
    presets = available_presets()
    assert {"ct-bone", "ct-skin-bone", "mr-head", "em-contours"} <= set(presets)
    mr = get_preset("mr-head")
    assert mr.modality == "MR" and isinstance(mr.classification, RegionBoundaries)
    em = get_preset("em-contours")
    assert em.modality == "EM" and isinstance(em.classification, IsovalueContours)
    surfaces = em.classification.surfaces
    assert len(surfaces) >= 3
    values = [s.value for s in surfaces]
    assert values == sorted(values) and len(set(values)) == len(values)
    assert len({s.color for s in surfaces}) == len(surfaces)
    opacities = [s.opacity for s in surfaces]
    assert opacities == sorted(opacities) and opacities[-1] == 1.0 and opacities[0] < 0.2
    with pytest.raises(PresetError, match="unknown preset 'nope'; valid: .*em-contours"):
        get_preset("nope")
