"""The viewer's slice viewports and layout: geometry, letters, crosshair, 3-D pick (no window)."""

import math

import numpy as np
import pytest

from volrend import Renderer, Scene
from volrend.camera import Camera
from volrend.scene import RegionBoundaries, Tissue
from volrend.volume import Volume
from volrend_app.viewer_layout import SLICE_ORDER, layout_viewports, viewport_at, viewport_pixels
from volrend_app.viewer_slices import (AXIS_LETTERS, index_to_world, patient_axis_of_index_axes, patient_letters,
                                       pick_point, slice_planes, world_to_index)

from phantoms import sphere_phantom

NZ, NY, NX = 4, 5, 6
DATA = np.arange(NZ * NY * NX, dtype=np.float32).reshape(NZ, NY, NX)


def rotation_z(degrees):
    a = math.radians(degrees)
    return np.array([[math.cos(a), -math.sin(a), 0.0], [math.sin(a), math.cos(a), 0.0], [0.0, 0.0, 1.0]])


def test_lps_volume_shows_the_array_planes_in_radiological_orientation():
    vol = Volume(DATA, spacing=(0.5, 0.7, 2.0), modality="CT")  # identity direction: i = L, j = P, k = S
    planes = slice_planes(vol)
    axial, coronal, sagittal = planes["axial"], planes["coronal"], planes["sagittal"]
    assert (axial.normal, coronal.normal, sagittal.normal) == (2, 1, 0)
    # rows go up the screen: axial has anterior (-j) up, so its rows run down the j axis
    assert np.array_equal(axial.image(vol.data, 3), vol.data[3, ::-1, :])
    assert np.array_equal(coronal.image(vol.data, 2), vol.data[:, 2, :])
    assert np.array_equal(sagittal.image(vol.data, 1), vol.data[:, :, 1])
    assert axial.pixel_size == (0.5, 0.7) and sagittal.pixel_size == (0.7, 2.0) and coronal.shape == (NZ, NX)
    assert axial.letters() == {"left": "R", "right": "L", "top": "A", "bottom": "P"}
    assert coronal.letters() == {"left": "R", "right": "L", "top": "S", "bottom": "I"}
    assert sagittal.letters() == {"left": "A", "right": "P", "top": "S", "bottom": "I"}


def test_a_flipped_volume_is_flipped_back_and_keeps_its_letters():
    # the bundled CT's direction: i toward the patient's right, j anterior, k superior
    vol = Volume(DATA, direction=np.diag([-1.0, -1.0, 1.0]), modality="CT")
    axial = slice_planes(vol)["axial"]
    assert np.array_equal(axial.image(vol.data, 0), vol.data[0, :, ::-1])
    assert axial.letters() == {"left": "R", "right": "L", "top": "A", "bottom": "P"}


def test_an_axis_permuted_volume_finds_its_axial_coronal_and_sagittal_axes():
    # a sagittal acquisition: i runs posterior, j inferior, k toward the patient's left
    direction = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    vol = Volume(DATA, direction=direction, modality="MR")
    assert patient_axis_of_index_axes(direction) == (1, 2, 0)
    planes = slice_planes(vol)
    assert planes["sagittal"].normal == 2 and planes["axial"].normal == 1 and planes["coronal"].normal == 0
    # sagittal: posterior (+i) right, superior (-j) up: rows run down j
    assert np.array_equal(planes["sagittal"].image(vol.data, 1), vol.data[1, ::-1, :])
    assert planes["sagittal"].letters() == {"left": "A", "right": "P", "top": "S", "bottom": "I"}
    assert planes["axial"].letters() == {"left": "R", "right": "L", "top": "A", "bottom": "P"}


def test_a_rotated_volume_is_labelled_with_its_true_directions():
    vol = Volume(DATA, direction=rotation_z(30.0), modality="CT")  # i: mostly L a little P; j: mostly P a little R
    axial = slice_planes(vol)["axial"]
    assert (axial.horizontal, axial.vertical, axial.horizontal_sign, axial.vertical_sign) == (0, 1, 1, -1)
    assert axial.letters() == {"right": "LP", "left": "RA", "top": "AL", "bottom": "PR"}
    assert np.allclose(axial.right, [math.cos(math.radians(30)), math.sin(math.radians(30)), 0.0])
    coronal = slice_planes(vol)["coronal"]
    assert coronal.letters() == {"right": "LP", "left": "RA", "top": "S", "bottom": "I"}
    # past 45 degrees the other in-plane axis runs closer to the screen's right
    steep = slice_planes(Volume(DATA, direction=rotation_z(60.0), modality="CT"))["axial"]
    assert steep.horizontal == 1 and steep.letters()["right"] == "LA"


def test_patient_letters_largest_component_first_small_ones_dropped():
    assert patient_letters((0.0, 0.0, -2.0)) == "I"
    assert patient_letters((0.2, -0.9, 0.1)) == "A"
    assert patient_letters((-0.5, 0.8, 0.3)) == "PR"
    # outside a patient frame: the world axes
    assert patient_letters((-0.5, 0.8, 0.3), AXIS_LETTERS) == "+y-x"
    axial = slice_planes(Volume(DATA, modality="EM"))["axial"]
    assert axial.letters(AXIS_LETTERS) == {"left": "-x", "right": "+x", "top": "-y", "bottom": "+y"}


@pytest.mark.parametrize("degrees", [0.0, 30.0, 125.0])
def test_crosshair_index_screen_world_round_trip(degrees):
    vol = Volume(DATA, spacing=(0.5, 0.7, 2.0), origin=(10.0, -20.0, 5.0), direction=rotation_z(degrees),
                 modality="CT")
    rng = np.random.default_rng(int(degrees))
    for _ in range(5):
        index = rng.uniform(0, 1, 3) * (np.array(vol.dims) - 1)
        world = index_to_world(vol, index)
        assert np.allclose(world_to_index(vol, world), index)
        for plane in slice_planes(vol).values():
            column, row, number = plane.to_screen(index)
            assert 0 <= column <= plane.shape[1] - 1 and 0 <= row <= plane.shape[0] - 1
            assert np.allclose(plane.to_index(column, row, number), index)
            # the crosshair lands on the pixel showing the voxel under it
            voxel = np.rint(index).astype(int)
            c, r, k = (int(round(v)) for v in plane.to_screen(voxel))
            assert plane.image(vol.data, k)[r, c] == vol.data[voxel[2], voxel[1], voxel[0]]


def test_a_click_in_3d_picks_the_first_visible_sample():
    vol = sphere_phantom(n=32, radius=0.3, value=1000.0)  # ball of radius 0.3 * 31 voxels about the centre
    classification = RegionBoundaries((Tissue(400.0, 0.0), Tissue(500.0, 1.0), Tissue(1000.0, 1.0)), gradient_scale=1.0)
    centre = vol.center
    camera = Camera(position=tuple(centre + np.array([0.0, -100.0, 0.0])), focal_point=tuple(centre),
                    view_up=(0.0, 0.0, 1.0), parallel_scale=20.0)
    scene = Scene(classification, camera, image_size=(24, 24))
    renderer = Renderer(vol)
    point = pick_point(renderer, scene, 12, 12)
    assert point is not None
    # on the near side of the ball, at its half-value surface (radius 0.3 * 31 = 9.3 voxels), within a voxel
    assert point[1] < centre[1] and abs(np.linalg.norm(point - centre) - 9.3) < 1.0
    assert abs(point[0] - centre[0]) < 1.0 and abs(point[2] - centre[2]) < 1.0
    assert pick_point(renderer, scene, 0, 0) is None  # a corner ray misses the ball
    assert pick_point(renderer, scene, 30, 3) is None  # outside the image
    # a perspective camera picks the same point on the view axis
    perspective = Scene(classification, Camera(position=camera.position, focal_point=camera.focal_point,
                                               view_up=camera.view_up, parallel_projection=False, view_angle=20.0),
                        image_size=(24, 24))
    near = pick_point(renderer, perspective, 12, 12)
    assert np.linalg.norm(near - point) < 1.0


def test_layouts_tile_the_window_without_overlap():
    size = (901, 640)
    for slices in (False, True):
        for panel in (False, True):
            ports = layout_viewports(size, slices, panel)
            assert set(ports) == {"3d"} | ({"panel"} if panel else set()) | (set(SLICE_ORDER) if slices else set())
            cover = np.zeros(size[::-1], int)
            for port in ports.values():
                x0, y0, w, h = viewport_pixels(port, size)
                assert w > 0 and h > 0
                cover[y0:y0 + h, x0:x0 + w] += 1
            assert (cover == 1).all()
    ports = layout_viewports(size, True, True)
    assert viewport_pixels(ports["3d"], size) == (300, 128, 601, 512)
    assert viewport_pixels(ports["axial"], size)[1] > viewport_pixels(ports["sagittal"], size)[1]  # axial on top
    assert viewport_at(ports, (10, 630), size) == "axial" and viewport_at(ports, (500, 5), size) == "panel"
    assert viewport_at(ports, (500, 400), size) == "3d" and viewport_at(ports, (901, 5), size) is None
