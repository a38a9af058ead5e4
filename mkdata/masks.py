"""Image masks of the face surface: from segmentation label maps, or derived from the mesh.

A mask is an (H, W) float32 array, 1 where the pixel shows face surface that the UV texture may
sample (skin, brows, nose, lips) and 0 for occluders (hair, hands, glasses), the eyes, the mouth
interior and the background.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from mkdata.errors import ConfigError, LabelMapError
from mkdata.render.filters import dilate, erode, normalised_blur
from mkdata.render.mesh_view import FaceView
from mkdata.resources import read_toml, resource_dir
from mkdata.settings import MeshMaskSettings
from mkdata.uv.regions import REGION_CODES


@dataclass(frozen=True)
class LabelOrder:
    """A segmentation label convention (``catalog/labels/<name>.toml``).

    Attributes:
        name: identifier ("celebamask19", "mt14").
        classes: class names by index.
        texture: classes that are face surface.
        holes: classes inside the face that are not skin (eyes, mouth).
        occluders: classes that hide the face.
    """

    name: str
    classes: tuple[str, ...]
    texture: tuple[str, ...]
    holes: tuple[str, ...] = ()
    occluders: tuple[str, ...] = ()

    def texture_ids(self) -> np.ndarray:
        return np.array([self.classes.index(c) for c in self.texture], dtype=np.int64)


def label_order_names() -> list[str]:
    return sorted(p.stem for p in (resource_dir("catalog") / "labels").glob("*.toml"))


def load_label_order(name: str) -> LabelOrder:
    """Load a label order by name, or from a TOML file path."""
    path = Path(name)
    if not path.suffix:
        path = resource_dir("catalog") / "labels" / f"{name}.toml"
        if not path.is_file():
            raise ConfigError(
                f"unknown label order {name!r}; known: {', '.join(label_order_names())}"
            )
    data = read_toml(path)
    try:
        classes = tuple(data["classes"])
        order = LabelOrder(
            name=data.get("name", path.stem),
            classes=classes,
            texture=tuple(data["texture"]),
            holes=tuple(data.get("holes", ())),
            occluders=tuple(data.get("occluders", ())),
        )
    except KeyError as exc:
        raise ConfigError(f"label order lacks {exc}", path) from exc
    unknown = [c for c in order.texture + order.holes + order.occluders if c not in classes]
    if unknown:
        raise ConfigError(f"label order names unknown classes {unknown}", path)
    return order


def resize_nearest(labels: np.ndarray, height: int, width: int) -> np.ndarray:
    """Nearest-neighbour resize of an (h, w) label map to (height, width) (pixel centres)."""
    h, w = labels.shape
    rows = np.minimum(((np.arange(height) + 0.5) * h / height).astype(np.int64), h - 1)
    cols = np.minimum(((np.arange(width) + 0.5) * w / width).astype(np.int64), w - 1)
    return labels[rows[:, None], cols[None, :]]


def mask_from_labels(
    labels: np.ndarray,
    image_size: tuple[int, int],
    order: LabelOrder,
    *,
    source: str = "<label map>",
    aspect_tolerance: float = 0.02,
) -> np.ndarray:
    """Face-surface mask from a label map, resized nearest-neighbour to the image.

    Raises:
        LabelMapError: the map's aspect ratio differs from the image's, or it holds class
            indices the label order does not have.
    """
    h, w = image_size
    lh, lw = labels.shape
    if abs((lw / lh) / (w / h) - 1.0) > aspect_tolerance:
        raise LabelMapError(
            f"label map is {lw}x{lh} but the image is {w}x{h}: the aspect ratios differ", source
        )
    top = int(labels.max(initial=0))
    if top >= len(order.classes):
        raise LabelMapError(
            f"label map holds class {top} but the {order.name} order has {len(order.classes)} "
            "classes (wrong --labels?)",
            source,
        )
    resized = resize_nearest(labels, h, w) if (lh, lw) != (h, w) else labels
    return np.isin(resized, order.texture_ids()).astype(np.float32)


def mask_from_mesh(
    image: torch.Tensor, view: FaceView, settings: MeshMaskSettings = MeshMaskSettings()
) -> torch.Tensor:
    """Face mask without a label map: the mesh coverage minus colour outliers.

    The mesh has no triangles over the eyes and the mouth opening, so those are excluded by
    construction. Inside the skin regions (forehead, nose, cheeks, chin, other skin) pixels whose
    log-chromaticity or luminance is far from the robust skin statistics are rejected as
    occluders; lips, brows and the eye surrounds keep all their pixels, since makeup there is
    legitimately far from skin colour.

    With ``settings.texture_threshold`` > 0, skin pixels whose fine detail stands far above the
    face's own are rejected too, where they reach the face's outer border
    (:func:`texture_outliers`): hair whose colour is close to the skin's (blond, light brown)
    passes the colour test but not this one.

    Args:
        image: (3, H, W) linear RGB.
        view: the face in the image.

    Returns:
        (H, W) float32 mask.
    """
    frags = view.fragments
    tid = frags.triangle_id
    region = torch.as_tensor(view.layout.triangle_region, device=tid.device)[tid.clamp(min=0)]
    skin_codes = torch.tensor(
        [
            REGION_CODES[n]
            for n in ("other_skin", "forehead", "nose", "left_cheek", "right_cheek", "chin")
        ],
        device=tid.device,
    )
    covered = frags.covered
    skin = covered & torch.isin(region, skin_codes)
    x0, y0 = frags.offset
    hh, ww = tid.shape
    window = image[:, y0 : y0 + hh, x0 : x0 + ww].to(torch.float64).clamp(min=1e-4)
    lum = window.mean(0)
    feats = torch.stack(
        [torch.log(window[0] / window[1]), torch.log(window[2] / window[1]), torch.log(lum)]
    )
    values = feats[:, skin]
    outlier = torch.zeros_like(covered)
    if values.shape[1] >= 50:
        med = values.median(dim=1).values
        mad = (values - med[:, None]).abs().median(dim=1).values * 1.4826 + 0.02
        # chromaticity only: luminance varies with shading, which is not occlusion
        z = ((feats[:2] - med[:2, None, None]).abs() / mad[:2, None, None]).amax(0)
        dark = lum < settings.dark_ratio * torch.exp(med[2])
        outlier = skin & ((z > settings.threshold) | dark)
        if settings.texture_threshold > 0:
            outlier |= texture_outliers(
                feats[2], skin, covered, view.face_width, settings.texture_threshold
            )
        radius = int(round(settings.min_blob_px * view.face_width / 256.0))
        outlier = dilate(erode(outlier, radius), radius) & skin
    mask = covered & ~outlier
    return view.full_size(mask.to(torch.float32))


#: :func:`texture_outliers` works at a resolution where the face is at most this wide (pixels)
TEXTURE_FACE_WIDTH = 256.0
#: its high-pass removes a Gaussian of this share of the face width, and averages the detail's
#: magnitude over a Gaussian window of this share (both fitted on mt-sample's label maps with
#: the threshold; ``benchmarks/bench_masks.py``)
TEXTURE_FINE = 1 / 150
TEXTURE_WINDOW = 1 / 80


def texture_outliers(
    log_luminance: torch.Tensor,
    skin: torch.Tensor,
    covered: torch.Tensor,
    face_width: float,
    threshold: float,
) -> torch.Tensor:
    """Skin pixels with far more fine detail than the face's skin, where they reach its border.

    The detail is |log Y - G_f * log Y| averaged over a window G_w (Y the luminance, G_f and G_w
    Gaussians of :data:`TEXTURE_FINE` and :data:`TEXTURE_WINDOW` of the face width), both
    normalised convolutions over the skin pixels, so that the eyes, the mouth and the background
    add no detail to the skin beside them. A pixel is a candidate where the log of its detail
    exceeds the skin's median by more than ``threshold`` (1.25: 3.5 times the median detail).
    Hair strands are such detail; so are a nostril's rim or a lash line, which lie inside the
    face: only candidates connected to the face's outer border are kept (hair, a hat and a
    glasses arm come in from outside the face; the eye and mouth openings do not count as border).
    Faces wider than :data:`TEXTURE_FACE_WIDTH` are measured at that width, so that the detail of
    a large photo's pores compares as it does in a small photo.

    Args:
        log_luminance: (h, w) log Y of the face's window.
        skin: (h, w) bool, the skin regions' covered pixels.
        covered: (h, w) bool, the mesh's coverage.
        face_width: the face's width in pixels of the window.
        threshold: log ratio of a pixel's detail to the skin's median detail.

    Returns:
        (h, w) bool.
    """
    from scipy import ndimage

    h, w = log_luminance.shape
    scale = min(1.0, TEXTURE_FACE_WIDTH / max(face_width, 1.0))
    maps = torch.stack([log_luminance.float(), skin.float(), covered.float()])
    if scale < 1.0:
        size = (max(1, round(h * scale)), max(1, round(w * scale)))
        maps = F.interpolate(maps[None], size=size, mode="area")[0]
        maps[1:] = (maps[1:] > 0.5).float()
    lum, weight, inside = maps[0:1], maps[1:2], maps[2] > 0
    width = face_width * scale
    low = normalised_blur(lum, weight, max(width * TEXTURE_FINE, 0.7), floor=1e-3)
    detail = normalised_blur((lum - low).abs(), weight, max(width * TEXTURE_WINDOW, 1.5), 1e-3)
    detail = torch.log(detail[0] + 1e-6)
    on_skin = weight[0] > 0
    if int(on_skin.sum()) < 50:
        return torch.zeros_like(skin)
    candidate = (detail - detail[on_skin].median() > threshold) & on_skin
    # the candidates' connected regions that reach the outer border (the holes filled first)
    filled = ndimage.binary_fill_holes(inside.cpu().numpy())
    border = filled & ~ndimage.binary_erosion(filled, iterations=max(2, int(width / 100)))
    components, _ = ndimage.label(candidate.cpu().numpy())
    touching = np.unique(components[border & (components > 0)])
    kept = torch.from_numpy(np.isin(components, touching[touching > 0])).to(skin.device)
    if scale < 1.0:
        kept = F.interpolate(kept[None, None].float(), size=(h, w), mode="nearest")[0, 0] > 0.5
    return kept & skin
