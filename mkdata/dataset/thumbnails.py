"""The PNG thumbnails of a built sample (:data:`THUMBNAILS`), sRGB, at most :data:`THUMB_SIZE`
pixels on their longer side: what ``mkdata report`` shows of each sample."""

from __future__ import annotations

from pathlib import Path

import numpy as np

THUMBNAILS = (
    "input",
    "uv",
    "albedo",
    "bare",
    "makeup_blend",
    "alpha",
    "shading",
    "specular",
    "render",
)


THUMB_SIZE = 128


def _thumb(array: np.ndarray, size: int = THUMB_SIZE) -> np.ndarray:
    from PIL import Image

    a = np.asarray(array, dtype=np.float32)
    h, w = a.shape[:2]
    scale = size / max(h, w)
    if scale >= 1:
        return a
    out = []
    for c in range(a.shape[2]):
        img = Image.fromarray(a[..., c], mode="F").resize(
            (max(1, round(w * scale)), max(1, round(h * scale))), Image.Resampling.BOX
        )
        out.append(np.asarray(img))
    return np.stack(out, axis=2)


def final_texture(made, diffuse_shading, specular):
    """The texture of bare skin + makeup under the refined shading, plus specular, in [0, 1]."""
    return (made.albedo * diffuse_shading + specular).clamp(0, 1)


def write_thumbnails(
    folder: Path, unwrapped, albedo, diffuse_shading, specular, made, render=None
) -> list[str]:
    """The sRGB PNG thumbnails of one sample (see :data:`THUMBNAILS`) from its step-0 result, the
    refined (3, N, N) albedo, diffuse shading and (1, N, N) specular, and the extractor's result.
    ``render``: the (3, H, W) :func:`final_texture` over the photo when already rendered (the
    Table 1 row ``final`` renders it). The photo's two (``input``, ``render``) show it about
    the face where the face is small in its frame (:func:`~mkdata.io.sheets.photo_window`)."""
    from mkdata.io.images import save_png_data, save_png_srgb, to_hwc
    from mkdata.io.sheets import over_checker, photo_window
    from mkdata.render.render_back import render_back

    u, m = unwrapped, made
    face = to_hwc(u.raster.covered.float())
    if render is None:
        render = render_back(
            final_texture(m, diffuse_shading, specular), u.view, u.image_tensor()
        ).image
    photo, render = u.image.linear, to_hwc(render)
    window = photo_window(u)
    if window is not None:  # a face small in its frame: the photo about the face
        x0, y0, x1, y1 = window
        photo, render = photo[y0:y1, x0:x1], render[y0:y1, x0:x1]
    maps = {
        "input": photo,
        "uv": over_checker(to_hwc(u.texture.observed), to_hwc(u.texture.visibility) > 0),
        "albedo": over_checker(to_hwc(albedo), face),
        "bare": over_checker(to_hwc(m.bare), face),
        "makeup_blend": over_checker(to_hwc(m.makeup_blend), face),
        "shading": over_checker(to_hwc(diffuse_shading) * 0.5, face),
        "specular": over_checker(np.repeat(to_hwc(specular), 3, axis=2) * 4, face),
        "render": render,
    }
    folder.mkdir(parents=True, exist_ok=True)
    names = []
    for name in THUMBNAILS:
        path = folder / f"{name}.png"
        if name == "alpha":
            save_png_data(path, _thumb(to_hwc(m.alpha))[..., 0])
        else:
            save_png_srgb(path, np.clip(_thumb(maps[name]), 0, 1))
        names.append(name)
    return names
