"""``volrend bench vtk``: the interleaved side-by-side runner (VTK itself not started here)."""

import pytest

from volrend.scene import Light, RegionBoundaries, Shading, Tissue
from volrend.volume import Volume
from volrend_app.bench import METHODS, run_case
from volrend_app.cli import main

from phantoms import sphere_phantom


def test_run_case_times_every_method_on_every_frame_and_counts_like_ch3():
    ball = sphere_phantom(28, radius=0.3)
    data = ball.data.copy()
    data[data < 1.0] = 0.0  # empty space around the ball, for the pyramid to skip
    vol = Volume(data)
    cls = RegionBoundaries((Tissue(0, 0.0, 0.8), Tissue(100, 0.9, (1.0, 0.6, 0.4))), gradient_scale=60.0)
    sh = Shading(ambient=0.2, diffuse=0.7, specular=0.2, lights=(Light(direction=(0.2, 0.3, 1.0)),))
    rows = run_case(vol, cls, sh, (32, 24), views=3, with_vtk=False, passes=2)
    assert set(rows) == {name for name, _, _ in METHODS}
    for row in rows.values():
        assert row["ms"] > 0 and row["rays_ms"] > 0
    brute, enum, term = rows["brute"], rows["enumeration"], rows["enum+term"]
    assert brute["cells"] == 0 < enum["cells"]
    # enumeration draws fewer samples but exactly the brute-force samples with α > 0;
    # termination draws fewer still
    assert brute["samples"] > enum["samples"] >= term["samples"] > 0
    assert brute["samples_nonzero"] == enum["samples_nonzero"] >= term["samples_nonzero"] > 0


@pytest.mark.parametrize("flag", ["--passes", "--views"])
def test_bench_rejects_a_count_below_one(flag, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["bench", "vtk", flag, "0"])
    assert exc.value.code == 2
    assert f"{flag} must be at least 1" in capsys.readouterr().err
