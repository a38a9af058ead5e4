"""Pictures of a makeup model: random samples, the components at -2..+2 standard deviations,
and the held-out reconstruction error against the number of components."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw

from mkdata.io.images import write_png
from mkdata.io.sheets import Panel, over_checker, save_sheet
from mkdata.model.makeup_model import MakeupModel


def _hwc(x: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(x.transpose(1, 2, 0))


def sample_panels(model: MakeupModel, textures: np.ndarray) -> list[Panel]:
    mask = model.pca.mask.astype(np.float32)
    albedos = model.made_up(textures)
    return [Panel(over_checker(_hwc(a), mask), f"sample {i + 1}") for i, a in enumerate(albedos)]


def save_samples_sheet(model: MakeupModel, textures: np.ndarray, path: str | Path) -> Path:
    return save_sheet(
        path, sample_panels(model, textures), columns=min(8, len(textures)), height=160
    )


def save_components_sheet(
    model: MakeupModel, path: str | Path, n: int = 5, sigmas=(-2, -1, 0, 1, 2)
) -> Path:
    """Row i: the mean plus sigma standard deviations of component i, shown as made-up faces."""
    mask = model.pca.mask.astype(np.float32)
    panels = []
    for i in range(min(n, model.n_components)):
        sd = float(np.sqrt(model.pca.explained_variance_[i]))
        codes = np.zeros((len(sigmas), model.n_components), np.float32)
        codes[:, i] = np.asarray(sigmas, np.float32) * sd
        for s, albedo in zip(sigmas, model.made_up(model.inverse_transform(codes))):
            panels.append(Panel(over_checker(_hwc(albedo), mask), f"PC{i + 1} {s:+d} sd"))
    return save_sheet(path, panels, columns=len(sigmas), height=160)


def save_curve_png(
    curves: dict[str, dict], path: str | Path, width: int = 520, height: int = 320
) -> Path:
    """Line plot of RMSE against the number of components, one line per model kind."""
    image = Image.new("RGB", (width, height), (255, 255, 255))
    draw = ImageDraw.Draw(image)
    left, right, top, bottom = 56, 16, 24, 40
    all_k = [int(k) for c in curves.values() for k in c]
    all_v = [float(v) for c in curves.values() for v in c.values()]
    if not all_k:
        return write_png(image, path, compress_level=6)  # PIL's default level
    kmax, vmax = max(all_k) or 1, max(all_v) * 1.05 or 1.0
    x = lambda k: left + (width - left - right) * k / kmax  # noqa: E731
    y = lambda v: height - bottom - (height - top - bottom) * v / vmax  # noqa: E731
    draw.line(
        [(left, top), (left, height - bottom), (width - right, height - bottom)], fill=(0, 0, 0)
    )
    for t in range(5):
        v = vmax * t / 4
        draw.text((4, y(v) - 6), f"{v:.3f}", fill=(0, 0, 0))
    for t in range(0, kmax + 1, max(1, kmax // 8)):
        draw.text((x(t) - 4, height - bottom + 4), str(t), fill=(0, 0, 0))
    draw.text((width // 2 - 60, height - 18), "number of components k", fill=(0, 0, 0))
    draw.text((left, 4), "held-out RMSE", fill=(0, 0, 0))
    colours = [(200, 40, 40), (40, 90, 200), (30, 150, 60), (150, 80, 160)]
    for j, (name, curve) in enumerate(curves.items()):
        points = sorted((int(k), float(v)) for k, v in curve.items())
        draw.line([(x(k), y(v)) for k, v in points], fill=colours[j % 4], width=2)
        draw.text((width - right - 110, top + 14 * j), name, fill=colours[j % 4])
    return write_png(image, path, compress_level=6)
