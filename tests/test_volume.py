import numpy as np
import pytest

from volrend.errors import VolumeError
from volrend.volume import Volume


def test_converts_to_contiguous_float32_and_keeps_geometry():
    data = np.arange(24, dtype=np.int16).reshape(2, 3, 4)[:, :, ::-1]
    vol = Volume(data, spacing=(0.5, 1.0, 2.0), origin=(1, 2, 3))
    assert vol.data.dtype == np.float32 and vol.data.flags.c_contiguous
    assert vol.dims == (4, 3, 2)
    assert vol.shape == (2, 3, 4)
    np.testing.assert_array_equal(vol.data, data.astype(np.float32))
    # voxel (i, j, k) = (3, 2, 1) lies at origin + spacing * index
    m = vol.index_to_world_matrix()
    np.testing.assert_allclose(m @ [3, 2, 1, 1], [1 + 1.5, 2 + 2.0, 3 + 2.0, 1])
    np.testing.assert_allclose(vol.world_to_index_matrix() @ m, np.eye(4), atol=1e-12)


def test_bounds_are_cells_half_a_voxel_beyond_centres():
    vol = Volume(np.zeros((2, 3, 4)), spacing=(1.0, 2.0, 3.0))
    c = vol.bounds_corners()
    np.testing.assert_allclose(c.min(axis=0), [-0.5, -1.0, -1.5])
    np.testing.assert_allclose(c.max(axis=0), [3.5, 5.0, 4.5])


@pytest.mark.parametrize("data, message", [
    (np.zeros((3, 3)), "must be 3-D"),
    (np.zeros((0, 3, 3)), "empty"),
    (np.array([[[1.0, np.nan]]]), "non-finite"),
    (np.array([[[1.0, np.inf]]]), "non-finite"),
    (np.array([[["a"]]]), "numeric"),
    (np.full((1, 1, 2), 1e300), "do not fit in float32"),
])
def test_bad_arrays_are_named(data, message):
    with pytest.raises(VolumeError, match=message):
        Volume(data)


def test_nan_position_is_reported():
    data = np.zeros((2, 2, 2))
    data[1, 0, 1] = np.nan
    with pytest.raises(VolumeError, match=r"\(1, 0, 1\)"):
        Volume(data)


@pytest.mark.parametrize("kwargs, message", [
    ({"spacing": (1, 0, 1)}, "spacing must be positive"),
    ({"spacing": (1, -2, 1)}, "spacing must be positive"),
    ({"spacing": (1, 1)}, "spacing must have 3"),
    ({"origin": (0, np.nan, 0)}, "origin must be finite"),
    ({"direction": np.ones((3, 3))}, "orthonormal"),
    ({"direction": np.eye(2)}, "3x3"),
    ({"default_window": (40, 0)}, "width > 0"),
])
def test_bad_geometry_is_named(kwargs, message):
    with pytest.raises(VolumeError, match=message):
        Volume(np.zeros((2, 2, 2)), **kwargs)


def test_errors_are_value_errors():
    assert issubclass(VolumeError, ValueError)


def test_downsampled_volume_averages_blocks_over_the_same_world_box():
    from volrend.resample import downsampled

    rng = np.random.default_rng(1)
    direction = np.array([[-1.0, 0, 0], [0, -1.0, 0], [0, 0, 1.0]])
    vol = Volume(rng.random((6, 8, 10)).astype(np.float32), spacing=(0.5, 0.7, 1.5), origin=(3.0, -2.0, 7.0),
                 direction=direction, modality="CT")
    coarse = downsampled(vol, 2)
    assert coarse.shape == (3, 4, 5) and coarse.spacing == (1.0, 1.4, 3.0) and coarse.modality == "CT"
    np.testing.assert_allclose(coarse.data[1, 2, 3], vol.data[2:4, 4:6, 6:8].mean(), rtol=1e-6)
    np.testing.assert_allclose(coarse.bounds_corners(), vol.bounds_corners(), atol=1e-9)  # even sizes: same box
    odd = downsampled(Volume(np.ones((5, 5, 5), np.float32)), 2)
    assert odd.shape == (3, 3, 3) and np.all(odd.data == 1.0)  # the last block averages what it has
    assert downsampled(vol, 1) is vol
