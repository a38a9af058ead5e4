"""Step 3, makeup extraction (paper Sec. 3.3): refined albedo D_f -> bare skin B, makeup M, alpha A.

``extract_materials(outdir)`` reads a ``mkdata decompose`` folder, runs an extractor on its
``albedo`` layer and rewrites ``materials.exr`` with the layers ``bare``, ``makeup``, ``alpha`` and
``makeup_blend`` added (atomically: the previous file stays whole until the new one replaces it).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from mkdata.errors import ConfigError, SchemaError
from mkdata.io.exr import read_exr, write_exr
from mkdata.makeup.bare_subspace import BareSubspace
from mkdata.makeup.prior_extractor import PriorExtractor
from mkdata.makeup.revision import extraction_revision
from mkdata.makeup.synthetic import MadeUp
from mkdata.steps.decompose import write_previews
from mkdata.uv.layout import UVRaster, load_layout, rasterize_layout


def load_extractor(spec: str = "prior", device: str = "cpu"):
    """An extractor from its spec:

    - ``prior``: the default, no checkpoint and no data;
    - ``prior:MODEL.npz``: the default with a bare-skin subspace, an ``albedo`` model of
      ``mkdata model fit DATASET --kind albedo --where "label == 'non-makeup'"`` (``mkdata build``
      fits its own into ``DATASET/models/``: ``prior:dataset``,
      :mod:`mkdata.dataset.bare_subspaces`);
    - ``prior:DATASET``, resolved first by
    :func:`mkdata.dataset.bare_subspaces.resolve_extractor_spec`
      into the file of the dataset's own subspace, fitted on all its non-makeup faces;
    - ``prior:NATURAL.json``: the default with the natural colours of other bare faces
      (``mkdata train prior``) instead of the shipped ones;
    - the path of a checkpoint of ``mkdata train coverage`` (the learned coverage of
      :mod:`mkdata.makeup.coverage`, the default extractor elsewhere) or of ``mkdata train
      extractor`` (E).
    """
    if spec == "prior":
        return PriorExtractor()
    if spec == "prior:dataset":
        raise ConfigError(
            "'prior:dataset' (the subspaces of a dataset's own non-makeup faces) is for mkdata "
            "build; "
            "here give 'prior', 'prior:MODEL.npz' (e.g. DATASET/models/bare-full-*.npz) or a "
            "checkpoint"
        )
    if spec.startswith("prior:") and Path(spec.removeprefix("prior:")).is_dir():
        raise ConfigError(
            "prior:DATASET names a dataset folder: resolve it to its subspace file first "
            "(mkdata.dataset.bare_subspaces.resolve_extractor_spec; the CLI does)",
            spec.removeprefix("prior:"),
        )
    if spec.startswith("prior:") and spec.endswith(".json"):
        from mkdata.makeup.natural_colours import NaturalColours

        return PriorExtractor(natural=NaturalColours.load(spec.removeprefix("prior:")))
    if spec.startswith("prior:"):
        return PriorExtractor(bare_subspace=BareSubspace.load(spec.removeprefix("prior:")))
    path = Path(spec)
    if not path.is_file():
        raise ConfigError(
            "no such extractor checkpoint (give 'prior' or a file from mkdata train coverage / "
            "extractor)",
            path,
        )
    from mkdata.io.checkpoints import read_checkpoint
    from mkdata.makeup.coverage import CHECKPOINT_FORMAT, CoverageExtractor
    from mkdata.makeup.training import LearnedExtractor

    state = read_checkpoint(path, device="cpu", what="extractor checkpoint")
    if state.get("format") == CHECKPOINT_FORMAT:
        return CoverageExtractor(state, device=device, name=f"coverage:{path.name}")
    return LearnedExtractor(path, device=device, state=state)


def made_up_layers(made: MadeUp) -> dict[str, np.ndarray]:
    hwc = lambda t: t.detach().cpu().permute(1, 2, 0).numpy()  # noqa: E731
    return {
        "bare": hwc(made.bare),
        "makeup": hwc(made.makeup),
        "alpha": hwc(made.alpha),
        "makeup_blend": hwc(made.makeup_blend),
    }


def extract_albedo(
    albedo: torch.Tensor,
    raster: UVRaster,
    extractor=None,
    *,
    visibility: torch.Tensor | None = None,
) -> MadeUp:
    """Run an extractor on a (3, N, N) albedo in the UV space of ``raster``; ``visibility``
    (N, N), where known, tells which texels the photo showed (the rest was completed)."""
    return (extractor or load_extractor()).extract(albedo, raster, visibility=visibility)


def extract_materials(
    outdir: str | Path, *, extractor: str = "prior", uv_layout: str | None = None
) -> tuple[MadeUp, dict]:
    """Add the makeup layers to ``outdir/materials.exr``; returns the result and the written paths.
    The EXR records the extractor's spec (``prior:DATASET`` resolved beforehand to its file)."""
    outdir = Path(outdir)
    model = load_extractor(extractor)  # a bad extractor file is reported before anything is read
    path = outdir / "materials.exr"
    if not path.is_file():
        raise SchemaError("no materials.exr here (run mkdata decompose first)", outdir)
    exr = read_exr(path)
    if "albedo" not in exr.layers:
        raise SchemaError("materials.exr has no 'albedo' layer", path)
    layout_name = exr.attributes.get("mkdata:uv_layout", "mp468-v1")
    if uv_layout is None and str(layout_name).startswith("obj:"):
        raise ConfigError(
            f"materials.exr is in layout {layout_name!r}: pass --uv-layout FILE.obj", path
        )
    layout = load_layout(uv_layout or layout_name)
    albedo = torch.from_numpy(exr.layer("albedo")).permute(2, 0, 1).contiguous()
    raster = rasterize_layout(layout, albedo.shape[-1])
    visibility = (
        torch.from_numpy(exr.layer("visibility")[..., 0].copy())
        if "visibility" in exr.layers
        else None
    )
    made = extract_albedo(albedo, raster, model, visibility=visibility)
    layers = {**exr.layers, **made_up_layers(made)}
    attributes = {
        **exr.provenance(),
        "mkdata:extractor": extractor,
        "mkdata:extraction_revision": extraction_revision(),
    }
    paths = {"materials.exr": write_exr(path, layers, kind="materials", attributes=attributes)}
    paths.update(write_previews(outdir / "previews", made_up_layers(made)))
    return made, paths
