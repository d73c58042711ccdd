"""The oblique clip plane: what lies behind it contributes nothing, and its cap shows the cut."""

import numpy as np
import pytest

from volrend import Renderer
from volrend.camera import Camera
from volrend.errors import SceneError
from volrend.scene import ClipPlane, RegionBoundaries, Sampling, Scene, Shading, Tissue
from volrend.stages.pyramid import plane_depths
from volrend.volume import Volume

SQRT_HALF = np.sqrt(0.5)


def _two_balls():
    """Two balls of 100 in zeros, radius 4, centred at (x, y, z) = (8, 14.5, 14.5) and (25, 14.5, 14.5)."""
    zz, yy, xx = np.mgrid[0:30, 0:30, 0:34].astype(np.float32)
    data = np.zeros((30, 30, 34), np.float32)
    for cx in (8.0, 25.0):
        r = np.sqrt((xx - cx) ** 2 + (yy - 14.5) ** 2 + (zz - 14.5) ** 2)
        data += 100.0 / (1.0 + np.exp((r - 4.0) * 2.0))
    return data


CLS = RegionBoundaries((Tissue(0, 0.0), Tissue(100, 1.0)), gradient_scale=20.0)
SHADING = Shading(specular=0.0)


def _scene(camera, size=(40, 40), **kw):
    return Scene(CLS, camera, shading=SHADING, image_size=size, sampling=Sampling(epsilon=0.0, step=0.5), **kw)


@pytest.mark.parametrize("camera", [
    Camera(position=(16.5, 14.5, -60), focal_point=(16.5, 14.5, 14.5), view_up=(0, 1, 0), parallel_scale=18),
    Camera(position=(60, 40, -50), focal_point=(16.5, 14.5, 14.5), view_up=(0, 1, 0), parallel_projection=False,
           view_angle=40.0),
], ids=["ortho", "oblique perspective"])
def test_nothing_behind_the_plane_contributes(camera):
    # an oblique plane between the balls keeps the right one (x > 16.5 on the axis): the
    # image equals the one of the volume with the left half zeroed
    data = _two_balls()
    clip = ClipPlane(point=(16.5, 14.5, 14.5), normal=(1.0, 0.15, -0.2), cap=False)
    zz, yy, xx = np.mgrid[0:30, 0:30, 0:34]
    behind = clip.signed_distance(np.stack([xx, yy, zz], axis=-1)) < 0
    zeroed = np.where(behind, 0.0, data).astype(np.float32)
    clipped = Renderer(Volume(data)).render(_scene(camera, clip=clip))
    reference = Renderer(Volume(zeroed)).render(_scene(camera))
    full = Renderer(Volume(data)).render(_scene(camera))
    diff = np.abs(clipped.rgba - reference.rgba)
    assert diff.max() < 0.02, diff.max()
    # and the clip did remove something: the left ball is in the full image
    assert np.abs(full.rgba - reference.rgba).max() > 0.5
    assert clipped.stats["stages"]["clip"] == "computed"


def test_the_cap_shows_the_cut_surface():
    # a solid block cut by a plane at 45 degrees, looked at along the plane's normal from
    # the removed side: without the cap the cut face is transparent (no gradient inside,
    # eq. 2.4) and the rays reach the far walls; with it they stop on the plane, lit
    # head-on, like the block with the removed half replaced by air
    data = np.zeros((30, 30, 30), np.float32)
    data[4:26, 4:26, 4:26] = 100.0
    vol = Volume(data)
    centre = np.array([14.5, 14.5, 14.5])
    normal = np.array([0.0, SQRT_HALF, SQRT_HALF])
    cam = Camera(position=tuple(centre - 60 * normal), focal_point=tuple(centre), view_up=(1, 0, 0),
                 parallel_scale=6)
    r = Renderer(vol)
    plain = r.render(_scene(cam, size=(32, 32), clip=ClipPlane(tuple(centre), tuple(normal), cap=False)))
    capped = r.render(_scene(cam, size=(32, 32), clip=ClipPlane(tuple(centre), tuple(normal), cap=True)))
    middle = (slice(8, 24), slice(8, 24))
    plane_depth = 60.0
    assert np.all(capped.rgba[middle + (3,)] > 0.9)
    assert np.abs(np.median(capped.depth[middle]) - plane_depth) < 2.0
    assert np.median(plain.depth[middle]) > plane_depth + 5  # past the cut, at the far walls
    # the cap is shaded with the plane's normal: the head light's angle to the view axis
    # gives ambient + diffuse |N·L| (eq. 2.1) on every pixel of the face
    light = SHADING.lights[0]
    toward_eye = abs(np.asarray(light.direction)[2]) / np.linalg.norm(light.direction)
    expected = SHADING.ambient + SHADING.diffuse * toward_eye
    np.testing.assert_allclose(capped.rgba[middle][..., :3].mean(), expected, atol=0.02)
    assert np.abs(capped.rgba[middle][..., 0] - expected).max() < 0.08


def test_plane_depths_match_the_rays():
    cam = Camera(position=(0, 0, -50), focal_point=(0, 0, 0), view_up=(0, 1, 0), parallel_projection=False,
                 view_angle=30.0)
    clip = ClipPlane(point=(0, 0, 5), normal=(0, 0, 1))
    near, far = plane_depths(clip, cam, 8, 6)
    np.testing.assert_allclose(near, 55.0)  # a plane facing the camera: the same depth for every ray
    assert np.all(far == np.inf)
    near, far = plane_depths(ClipPlane(point=(0, 0, 5), normal=(0, 0, -1)), cam, 8, 6)
    np.testing.assert_allclose(far, 55.0)
    assert np.all(near == -np.inf)


def test_moving_the_plane_recomputes_no_gradients_and_scenes_check_it():
    vol = Volume(_two_balls())
    r = Renderer(vol)
    cam = Camera(position=(15, 14.5, -60), focal_point=(15, 14.5, 14.5), view_up=(0, 1, 0), parallel_scale=18)
    r.render(_scene(cam, clip=ClipPlane((15, 14, 14), (1, 0, 0))))
    st = r.render(_scene(cam, clip=ClipPlane((17, 14, 14), (1, 0, 0)))).stats["stages"]
    assert st["clip"] == st["pyramid"] == st["ray_bounds"] == "computed"
    assert st["gradient"] == st["opacity"] == "reused"
    assert r.render(_scene(cam)).stats["stages"]["clip"] == "skipped"
    with pytest.raises(SceneError, match="normal must not be zero"):
        ClipPlane((0, 0, 0), (0, 0, 0))
    with pytest.raises(SceneError, match="3 finite"):
        ClipPlane((0, 0), (0, 0, 1))
    with pytest.raises(SceneError, match="'composite' only"):
        _scene(cam, clip=ClipPlane((0, 0, 0), (0, 0, 1)), blend="mip")
