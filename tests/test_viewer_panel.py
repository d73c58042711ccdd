"""The viewer's transfer-function panel: its data (no window)."""

import numpy as np
import pytest

from volrend.registry import get_preset
from volrend.scene import Isosurface, IsovalueContours
from volrend.transfer_function import TransferFunction
from volrend.volume import Volume
from volrend_app.viewer_panel import (STRIP_ROWS, PanelContent, column_to_value, compose_panel, curve_rows, log_heights,
                                      opacity_profile, value_histogram, value_to_column, window_gray_profile)

COLUMNS, ROWS = 200, 60


@pytest.fixture(scope="module")
def ct_like():
    """A small volume spanning -1000 .. 3000 (the panel's axis: 20 units a column)."""
    rng = np.random.default_rng(3)
    data = rng.normal(40.0, 300.0, size=(6, 10, 12)).clip(-1000, 3000)
    data.flat[0], data.flat[1] = -1000.0, 3000.0
    return Volume(data, units="HU", modality="CT")


def test_histogram_counts_every_value_once_in_its_bin():
    data = np.array([0.0, 0.5, 0.99, 1.0, 2.5, 4.0, 4.0, -1.0, 5.0])
    counts, edges = value_histogram(data, bins=4, value_range=(0.0, 4.0))
    # bins [0,1) [1,2) [2,3) [3,4]: the top edge is in the last bin, outside values are not counted
    assert counts.tolist() == [3, 1, 1, 2]
    assert np.allclose(edges, [0, 1, 2, 3, 4])
    heights = log_heights(counts)
    assert heights.max() == 1.0 and np.allclose(heights, np.log1p(counts) / np.log1p(3))


def test_histogram_of_a_large_volume_reads_an_even_stride():
    data = np.arange(1000, dtype=np.float64)
    counts, _ = value_histogram(data, bins=10, value_range=(0, 1000), max_samples=100)
    assert counts.tolist() == [10] * 10  # every 10th value: 100 samples, 10 per bin


def test_panel_histogram_is_one_bin_per_column(ct_like):
    content = PanelContent(ct_like, (COLUMNS, ROWS))
    assert content.value_range == (-1000.0, 3000.0)
    assert content.counts.sum() == ct_like.data.size and content.counts.size == COLUMNS
    assert content.histogram.shape == (ROWS, COLUMNS)
    # the tallest bin's bar reaches the top of the histogram area, an empty bin has none
    tallest = int(np.argmax(content.counts))
    assert content.histogram[0, tallest] == 1.0
    empty = np.flatnonzero(content.counts == 0)
    assert empty.size and content.histogram[:, empty].sum() == 0


def test_ramps_move_with_the_level_exactly_one_column_per_column_of_value(ct_like):
    preset = get_preset("ct-skin-bone")
    content = PanelContent(ct_like, (COLUMNS, ROWS))
    step = (3000.0 - -1000.0) / COLUMNS
    base, _ = opacity_profile(preset.classification_for(0.0, 1400.0), content.values)
    moved, _ = opacity_profile(preset.classification_for(7 * step, 1400.0), content.values)
    assert base.max() == 1.0 and np.count_nonzero(base) > 20
    assert np.allclose(moved[7:], base[:-7], atol=1e-9)  # 7 columns of value: 7 columns right
    # the ramps start where the moved first tissue is (the ramp rises from 0 at -700 HU)
    first = preset.classification_for(7 * step, 1400.0).tissues[0].value
    assert first == pytest.approx(-700.0 + 7 * step)
    assert np.all(moved[content.values <= first] == 0) and moved[content.values > first][0] > 0


def test_ramps_stretch_with_the_width_about_the_level(ct_like):
    preset = get_preset("ct-skin-bone")
    content = PanelContent(ct_like, (COLUMNS, ROWS))
    m = int(np.argmin(np.abs(content.values - 0.0)))
    level = float(content.values[m])  # a column centre, so doubling maps centres to centres
    narrow, _ = opacity_profile(preset.classification_for(level, 700.0), content.values)
    wide, _ = opacity_profile(preset.classification_for(level, 1400.0), content.values)
    k = np.arange(COLUMNS)
    far = m + 2 * (k - m)
    ok = (far >= 0) & (far < COLUMNS)
    assert ok.sum() > 80
    assert np.allclose(wide[far[ok]], narrow[k[ok]], atol=1e-9)


def test_the_drawn_curve_and_fill_follow_the_profile(ct_like):
    preset = get_preset("ct-skin-bone")
    content = PanelContent(ct_like, (COLUMNS, ROWS))
    classification = preset.classification_for(0.0, 1400.0)
    image = content.image(classification, 0.0, 1400.0)
    assert image.shape == (ROWS, COLUMNS, 3) and image.dtype == np.uint8
    profile, colors = opacity_profile(classification, content.values)
    tops = curve_rows(profile, ROWS)
    flat = np.flatnonzero(profile == 1.0)
    column = int(flat[len(flat) // 2])  # inside the opaque bone plateau: the curve is on the top row
    assert tops[column] == 0 and (image[0, column] == 255).all()
    # below the curve: the base color (bone, light) blended over the histogram; above it nothing white
    skin = int(np.argmax(np.where(profile < 0.4, profile, 0)))  # the skin ramp's peak, 0.35
    below = image[tops[skin] + 2: ROWS - STRIP_ROWS, skin].astype(int)
    assert (below.max(axis=1) > 40).all()
    assert (image[: tops[skin] - 1, skin] < 200).all()
    # the bottom strip shows the base color by value
    assert np.allclose(image[-1].astype(int), np.rint(np.clip(colors, 0, 1) * 255), atol=1)
    # zero opacity: no fill, no curve above the bottom row of the area
    clear = int(np.flatnonzero(profile == 0)[0])
    assert tops[clear] == ROWS - STRIP_ROWS - 1


def test_projection_panel_is_the_gray_window(ct_like):
    content = PanelContent(ct_like, (COLUMNS, ROWS))
    gray = window_gray_profile(content.values, 400.0, 800.0)
    assert gray[content.values < 0].max() == 0 and gray[content.values > 800].min() == 1
    assert content.values[70] == 410.0 and gray[70] == pytest.approx(410.0 / 800.0)  # (f - (L - W/2)) / W
    image = content.image(get_preset("ct-skin-bone").classification, 400.0, 800.0, blend="mip")
    assert np.allclose(image[-1, :, 0], np.rint(gray * 255), atol=1)  # the gray bar
    assert (image[-1, :, 0] == image[-1, :, 1]).all() and (image[-1, :, 1] == image[-1, :, 2]).all()
    low, high = content.window_columns(400.0, 800.0)
    assert low == pytest.approx(value_to_column(0.0, content.value_range, COLUMNS)) == pytest.approx(50.0)
    assert high == pytest.approx(90.0)
    assert column_to_value(low, content.value_range, COLUMNS) == pytest.approx(0.0)  # the inverse
    assert column_to_value(COLUMNS, content.value_range, COLUMNS) == pytest.approx(3000.0)


def test_isovalue_surfaces_are_spikes_at_their_values_and_transfer_functions_their_scalar_opacity():
    values = np.linspace(0.5, 99.5, 100)  # column centres of 0 .. 100
    contours = IsovalueContours((Isosurface(30.0, 0.6, color=(1, 0, 0)), Isosurface(70.2, 0.9, color=(0, 0, 1))))
    opacity, colors = opacity_profile(contours.with_window(60.3, 40.0), values)
    # with_window(60.3, 40) from (50.1, 40.2): 30 -> 40.3, 70.2 -> 80.3, in the columns of 40.5 and 80.5
    assert np.flatnonzero(opacity).tolist() == [40, 80]
    assert opacity[40] == 0.6 and opacity[80] == 0.9
    assert colors[0].tolist() == [1, 0, 0] and colors[-1].tolist() == [0, 0, 1]
    tf = TransferFunction(((10.0, 0.0), (50.0, 0.5), (90.0, 0.0)), ((0.0, (1, 1, 1)), (100.0, (1, 0, 0))))
    opacity, colors = opacity_profile(tf, values)
    assert np.allclose(opacity, tf.scalar_opacity(values)) and 0.49 < opacity.max() < 0.5


def test_compose_panel_keeps_the_histogram_where_nothing_is_drawn():
    histogram = np.zeros((20, 5), np.float32)
    histogram[5:12, 2] = 1.0
    image = compose_panel(histogram, np.zeros(5), np.ones((5, 3)), np.zeros((5, 3)))
    assert image[6, 2, 0] == round(0.28 * 255) and image[6, 1, 0] == 0
