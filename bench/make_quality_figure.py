"""Render the README's image-quality picture: ``python bench/make_quality_figure.py``
writes bench/quality.png.

The bundled CT head (0.96 x 0.96 x 1.5 mm), skin over bone (``ct-skin-bone``), seen
from the front and a little above so the forehead and the vertex, where the skin runs
nearly parallel to the slices, fill the upper half; four panels at the default step:
pre-classification (the thesis, the default), post-classification, post-classification
with pre-integration, and post-classification with jittered ray starts.
"""

from pathlib import Path

import numpy as np

from volrend import Renderer, data
from volrend.camera import orbit_camera
from volrend.output import write_image
from volrend.registry import get_preset
from volrend.scene import Sampling, Scene

SIZE = (224, 224)
PANELS = (("pre (default)", {}), ("post", {"classification": "post"}),
          ("post + pre-integration", {"classification": "post", "preintegrated": True}),
          ("post + jitter", {"classification": "post", "jitter": True}),
          ("post + normals 1.5 mm", {"classification": "post", "normal_smoothing": 1.5}))


def label(image, text):
    """Write ``text`` into the top-left corner of an (h, w, 3) uint8 image (matplotlib's
    font rasteriser, no window)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    h, w = image.shape[:2]
    fig = plt.figure(figsize=(w / 100, h / 100), dpi=100)
    ax = fig.add_axes([0, 0, 1, 1])
    ax.imshow(image)
    ax.axis("off")
    ax.text(6, 16, text, color="yellow", fontsize=9)
    fig.canvas.draw()
    out = np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()
    plt.close(fig)
    return out


def main():
    ct = data.load_ct_head()
    preset = get_preset("ct-skin-bone")
    camera = orbit_camera(ct, azimuth=15, elevation=35, zoom=1.6)
    renderer = Renderer(ct)
    tiles = []
    for name, kwargs in PANELS:
        scene = Scene(preset.classification, camera, shading=preset.shading, image_size=SIZE,
                      sampling=Sampling(**kwargs))
        tiles.append(label(renderer.render(scene).to_uint8()[..., :3], name))
    out = Path(__file__).with_name("quality.png")
    write_image(out, np.concatenate(tiles, axis=1))
    print(out)


if __name__ == "__main__":
    main()
