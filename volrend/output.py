"""Atomic image and animation output.

Every file is written to a temporary name in the destination folder and renamed into
place, so an interrupted or failed run never leaves a half-written file behind.
"""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
from pathlib import Path

import numpy as np

from .errors import VolrendError

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".bmp")


@contextlib.contextmanager
def atomic_path(path):
    """Yield a temporary path beside ``path``; rename it onto ``path`` on success."""
    path = Path(path)
    folder = path.parent if str(path.parent) else Path(".")
    if not folder.exists():
        raise VolrendError(f"output folder {folder} does not exist")
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=path.suffix, dir=folder)
    os.close(fd)
    try:
        yield Path(tmp)
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600 files; outputs get the usual mode
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def write_image(path, pixels: np.ndarray) -> Path:
    """Write an (h, w, 3|4) uint8 or (h, w) array as an image, atomically."""
    from PIL import Image as PILImage

    path = Path(path)
    if path.suffix.lower() not in IMAGE_SUFFIXES:
        raise VolrendError(f"{path}: unsupported image type {path.suffix!r}; use one of {', '.join(IMAGE_SUFFIXES)}")
    with atomic_path(path) as tmp:
        PILImage.fromarray(np.ascontiguousarray(pixels)).save(tmp, format=_pil_format(path))
    return path


def _pil_format(path: Path) -> str:
    return {".jpg": "JPEG", ".jpeg": "JPEG", ".tif": "TIFF", ".tiff": "TIFF"}.get(path.suffix.lower(),
                                                                                path.suffix[1:].upper())


def write_animation(path, frames, fps: float = 12.0) -> Path:
    """Write frames as an animated GIF or an MP4, atomically, taking them one at a time.

    Parameters
    ----------
    path : str or Path
        ``.gif`` or ``.mp4``.
    frames : iterable of (h, w, 3|4) uint8 arrays
        Consumed as written (a generator may render each frame when asked): an MP4 is
        encoded frame by frame (ffmpeg through imageio), so no frame is kept; a GIF keeps
        each frame's palette indices (one byte a pixel) until the file is written.
    fps : float
        Frames per second.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix == ".gif":
        from PIL import Image as PILImage

        # each RGB frame to its adaptive palette as it comes (what the GIF writer does to
        # an RGB frame itself, so the file is the same as from the RGB frames)
        images = [PILImage.fromarray(np.ascontiguousarray(f)).convert("P", palette=PILImage.Palette.ADAPTIVE)
                  for f in frames]
        if not images:
            raise VolrendError(f"{path}: an animation needs at least one frame")
        with atomic_path(path) as tmp:
            images[0].save(tmp, format="GIF", save_all=True, append_images=images[1:],
                           duration=int(round(1000 / fps)), loop=0)
        return path
    if suffix == ".mp4":
        try:
            import imageio.v2 as imageio
        except ImportError:
            raise VolrendError("MP4 output needs the video extra: pip install 'volrend[video]'") from None
        frames = iter(frames)
        first = next(frames, None)
        if first is None:
            raise VolrendError(f"{path}: an animation needs at least one frame")
        check_video_size(path, first.shape[1], first.shape[0])
        with atomic_path(path) as tmp:
            # 2-pixel blocks: an even frame is encoded at its own size (imageio's default of
            # 16 would stretch a 50x50 turntable to 64x64, with a warning on stderr)
            writer = imageio.get_writer(tmp, format="FFMPEG", mode="I", fps=fps, macro_block_size=2)
            try:
                writer.append_data(np.ascontiguousarray(first))
                for frame in frames:
                    writer.append_data(np.ascontiguousarray(frame))
            finally:
                writer.close()
        return path
    raise VolrendError(f"{path}: animations are written as .gif or .mp4, not {suffix!r}")


def check_video_size(path, width: int, height: int) -> None:
    """Refuse an MP4 frame size that H.264 in 4:2:0 cannot hold unchanged (an odd width or
    height: its colour planes are half the size of the frame).

    Raises
    ------
    VolrendError
        Naming the file, the size and the nearest even size.
    """
    if width % 2 or height % 2:
        raise VolrendError(f"{path}: MP4 video needs an even width and height, got {width}x{height} "
                           f"(e.g. --size {width + width % 2}x{height + height % 2})")


def write_json(path, obj) -> Path:
    """Write ``obj`` as indented JSON, atomically."""
    path = Path(path)
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(obj, indent=2, default=_json_default) + "\n")
    return path


def _json_default(obj):
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def frame_paths(pattern, count: int) -> list:
    """Numbered file names for a turntable: ``out.png`` → ``out_000.png``, ``out_001.png`` ...

    A name holding ``{}`` or a printf field such as ``%03d`` is filled in instead.
    """
    pattern = str(pattern)
    width = max(3, len(str(count - 1)))
    if "{" in pattern and "}" in pattern:
        return [Path(pattern.format(i)) for i in range(count)]
    if "%" in pattern:
        return [Path(pattern % i) for i in range(count)]
    p = Path(pattern)
    return [p.with_name(f"{p.stem}_{i:0{width}d}{p.suffix}") for i in range(count)]
