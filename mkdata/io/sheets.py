"""Contact sheets: labelled panels of images and texture maps, written as sRGB PNG."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw

from mkdata.color import linear_to_srgb
from mkdata.io.images import write_png


@dataclass(frozen=True)
class Panel:
    """One tile: (H, W, 3) linear RGB (or (H, W) grey) and a caption; ``data`` skips sRGB
    encoding; ``window``: (x0, y0, x1, y1) pixels of the image the tile shows (all when None;
    :func:`face_window`)."""

    image: np.ndarray
    title: str
    data: bool = False
    window: tuple[int, int, int, int] | None = None


#: A photo's panels show the face with this much of its box's size around it on each side
#: (:func:`face_window`): forehead, hair, ears and neck.
FACE_CONTEXT = 0.75


def face_window(
    box: tuple[float, float, float, float], height: int, width: int
) -> tuple[int, int, int, int] | None:
    """The part of a (height, width) photo that its sheets show: the face's box (x0, y0, x1, y1)
    grown by ``FACE_CONTEXT`` of its size on each side and clipped to the photo, where that is
    under half the photo's area (a face small in its frame); None, the whole photo, otherwise."""
    x0, y0, x1, y1 = box
    grow_x, grow_y = FACE_CONTEXT * (x1 - x0), FACE_CONTEXT * (y1 - y0)
    left, top = max(0, int(x0 - grow_x)), max(0, int(y0 - grow_y))
    right, bottom = min(width, int(np.ceil(x1 + grow_x))), min(height, int(np.ceil(y1 + grow_y)))
    if right <= left or bottom <= top or (right - left) * (bottom - top) >= 0.5 * height * width:
        return None
    return left, top, right, bottom


def photo_window(item) -> tuple[int, int, int, int] | None:
    """:func:`face_window` of anything that holds a detected face and its photo (``geometry``
    and ``image``: a step-0 result, a loaded run folder)."""
    return face_window(item.geometry.box, *item.image.linear.shape[:2])


def _to_rgb8(panel: Panel, height: int) -> Image.Image:
    a = np.asarray(panel.image, dtype=np.float32)
    if panel.window is not None:
        x0, y0, x1, y1 = panel.window
        a = a[y0:y1, x0:x1]
    if a.ndim == 2:
        a = np.repeat(a[..., None], 3, axis=2)
    factor = a.shape[0] // (4 * height)
    if factor >= 2:
        # a large photo (a 30-megapixel portrait): average factor x factor blocks (in linear
        # light) before the encoding and the Lanczos resize, which are then about factor^2 times
        # cheaper; panels up to 8x the tile height are resized as they are
        h, w = (a.shape[0] // factor) * factor, (a.shape[1] // factor) * factor
        a = a[:h, :w].reshape(h // factor, factor, w // factor, factor, -1).mean((1, 3))
    a = np.clip(a[..., :3], 0, 1) if panel.data else linear_to_srgb(a[..., :3])
    img = Image.fromarray(np.round(a * 255).astype(np.uint8))
    width = max(1, round(img.width * height / img.height))
    return img.resize((width, height), Image.Resampling.LANCZOS)


def checker(size: int, squares: int = 16) -> np.ndarray:
    """(size, size, 3) light/dark grey checkerboard in linear RGB, the backdrop of textures."""
    idx = np.arange(size) * squares // size
    board = ((idx[:, None] + idx[None, :]) % 2).astype(np.float32)
    return np.repeat((0.18 + 0.12 * board)[..., None], 3, axis=2)


def over_checker(rgb: np.ndarray, alpha: np.ndarray) -> np.ndarray:
    """Composite a linear texture over a checkerboard with ``alpha`` (H, W) in [0, 1]."""
    back = checker(rgb.shape[0])
    a = np.clip(alpha, 0, 1)[..., None]
    return rgb * a + back * (1 - a)


def save_sheet(
    path: str | Path, panels: list[Panel], *, height: int = 256, columns: int | None = None
) -> Path:
    """Write panels side by side (``columns`` per row), each captioned, as one PNG."""
    tiles = [_to_rgb8(p, height) for p in panels]
    columns = columns or len(tiles)
    rows = [tiles[i : i + columns] for i in range(0, len(tiles), columns)]
    caption = 18
    width = max(sum(t.width for t in row) + 4 * (len(row) + 1) for row in rows)
    sheet = Image.new("RGB", (width, len(rows) * (height + caption + 4) + 4), (24, 24, 24))
    draw = ImageDraw.Draw(sheet)
    y = 4
    k = 0
    for row in rows:
        x = 4
        for tile in row:
            sheet.paste(tile, (x, y + caption))
            draw.text((x + 2, y + 3), panels[k].title, fill=(230, 230, 230))
            x += tile.width + 4
            k += 1
        y += height + caption + 4
    return write_png(sheet, path)


def draw_wireframe(
    image: np.ndarray, points: np.ndarray, triangles: np.ndarray, colour=(0.0, 1.0, 0.4)
) -> np.ndarray:
    """Draw triangle edges (pixel coordinates) over a linear (H, W, 3) image; returns a copy."""
    srgb = Image.fromarray(np.round(linear_to_srgb(image) * 255).astype(np.uint8))
    draw = ImageDraw.Draw(srgb)
    rgb = tuple(int(c * 255) for c in colour)
    edges = {tuple(sorted((int(t[i]), int(t[(i + 1) % 3])))) for t in triangles for i in range(3)}
    for a, b in edges:
        draw.line([tuple(points[a][:2]), tuple(points[b][:2])], fill=rgb, width=1)
    out = np.asarray(srgb, dtype=np.float32) / 255.0
    from mkdata.color import srgb_to_linear

    return srgb_to_linear(out)
