"""Training examples for the learned coverage: looks painted on bare portraits, decomposed.

For every bare portrait of a folder, the bare photo and ``looks`` painted versions of it go through
the real ``mkdata run`` path; each run's refined albedo, with the painted opacity of each product
mapped into its UV space and, for a painted face, B* (:func:`photo_bare_albedo`, the removal
head's target), is a :class:`~mkdata.makeup.coverage_training.CoverageExample`. Two painters
(both image space, the photo's own shading): ``wide`` (:mod:`mkdata.evaluation.training_looks`,
the default: drawn shapes, colours and opacities far wider than the evaluation's, with eyeliner)
and ``eval`` (the looks ``mkdata eval removal`` paints, :mod:`mkdata.evaluation.removal`). The
work folder has the layout of ``mkdata eval removal``'s cases (``NAME-bare/``, ``NAME-lookK/`` for
``eval``, ``NAME-wideK/`` for ``wide``), and a run already there for the same image file and preset
is reused. :func:`mixed_examples` joins several painters' looks on the same faces
(``--painter`` given more than once, :func:`parse_painters`).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from mkdata.errors import MkdataError
from mkdata.evaluation.face_paint import PRODUCTS
from mkdata.evaluation.removal import (
    _read_linear,
    _run,
    bare_case,
    bare_portraits,
    paint_case,
    preset_detector,
)
from mkdata.evaluation.training_looks import paint_training_case
from mkdata.io.files import check_not_above, mark_cases_folder
from mkdata.makeup.coverage import PRODUCTS as COVERAGE_PRODUCTS
from mkdata.makeup.coverage_training import CoverageExample

PAINTERS = ("wide", "eval")


def parse_painters(specs: list[str], looks: int, seed: int) -> list[tuple[str, int, int]]:
    """``--painter`` values ``NAME[:LOOKS[:SEED]]`` -> ``[(name, looks, seed)]``; a part left out
    is ``looks`` / ``seed``. A one-line error for an unknown painter, a bad number, or a painter
    named twice with the same seed (the same looks twice)."""
    out = []
    for spec in specs:
        name, *numbers = str(spec).split(":")
        if name not in PAINTERS or len(numbers) > 2:
            raise MkdataError(
                f"unknown painter {spec!r} (NAME[:LOOKS[:SEED]], NAME one of {', '.join(PAINTERS)})"
            )
        try:
            values = [int(v) for v in numbers]
        except ValueError:
            raise MkdataError(f"bad painter {spec!r}: LOOKS and SEED are whole numbers") from None
        n, s = (values + [looks, seed][len(values) :])[:2]
        if n < 1:
            raise MkdataError(f"bad painter {spec!r}: LOOKS must be >= 1")
        if any((name, s) == (o[0], o[2]) for o in out):
            raise MkdataError(f"painter {name!r} named twice with seed {s}")
        out.append((name, n, s))
    if not out:
        raise MkdataError("no painter given")
    return out


def uv_map(portrait, image_map: np.ndarray) -> torch.Tensor:
    """An (H, W) map of the photo sampled at every texel of ``portrait``'s UV raster -> (N, N),
    or an (H, W, C) one -> (C, N, N) (bilinear; 0 off the face and outside the photo)."""
    from mkdata.render.unwrap import sample_image

    raster = portrait.raster
    tris = torch.as_tensor(raster.layout.triangles)
    xy = raster.fragments.interpolate(portrait.view.vertices, tris)[..., :2]
    image = torch.from_numpy(np.ascontiguousarray(image_map)).float()
    channels = image[None] if image.ndim == 2 else image.permute(2, 0, 1).contiguous()
    values = sample_image(channels, xy.float()) * raster.covered
    return values[0] if image.ndim == 2 else values


#: the diffuse shading below this counts as this much when the photo's change is divided by it
#: (:func:`photo_bare_albedo`): dark texels (nostrils, lash lines) would blow the change up
SHADING_FLOOR = 0.05


def photo_bare_albedo(portrait, bare_photo: np.ndarray, painted_photo: np.ndarray) -> torch.Tensor:
    """B*, the albedo that under the painted run's own diffuse shading S and specular R^s
    reproduces the unpainted photo: B* = D + map(I - I') / S, clamped to [0, 1]; I and I' the
    (H, W, 3) linear unpainted and painted photos, ``portrait`` the run of I', D its refined
    albedo, map the photo sampled at its texels (:func:`uv_map`). ``edit --sigma 1`` with B* as
    the bare skin adds to the photo the change (B* - D) S = map(I - I'), which is the painting
    taken off. Meaningful on the texels the photo shows (weigh by the run's visibility); (3, N, N).
    """
    change = uv_map(portrait, bare_photo - painted_photo)
    albedo = portrait.layer("albedo")
    shading = portrait.layer("diffuse_shading").clamp(min=SHADING_FLOOR)
    return (albedo + change / shading).clamp(0, 1)


def painted_examples(
    folder: Path,
    work: Path,
    *,
    config,
    looks: int = 3,
    seed: int = 1,
    painter: str = "wide",
    limit: int | None = None,
    device: str = "cpu",
    progress=None,
) -> tuple[list[CoverageExample], dict]:
    """Paint, decompose and map ``looks`` looks on every bare portrait of ``folder`` (see the
    module docstring); returns the examples (the bare face first, then its looks) and a record of
    what they were made from. ``progress(done, total, name)`` after each run."""
    assert tuple(COVERAGE_PRODUCTS) == tuple(PRODUCTS)
    if painter not in PAINTERS:
        raise MkdataError(f"unknown painter {painter!r} (one of {', '.join(PAINTERS)})")
    check_not_above(work, folder, "the training's cases folder")
    paths = bare_portraits(folder)[:limit]
    if not paths:
        raise MkdataError("no portraits here", folder)
    work.mkdir(parents=True, exist_ok=True)
    mark_cases_folder(work, {"made_by": "mkdata train coverage", "folder": str(folder)})
    examples, skipped = [], []
    total, done = len(paths) * (looks + 1), 0
    with preset_detector(config) as detector:
        for path in paths:
            try:
                bare, regions, shading, bare_png = bare_case(path, work, detector)
            except (MkdataError, ValueError) as exc:
                skipped.append({"source_path": str(path), "reason": str(exc)})
                done += looks + 1
                continue
            cases = [(f"{path.stem}-bare", bare_png, None)]
            for k in range(looks):
                if painter == "wide":
                    name, opacities = paint_training_case(
                        work, path, bare, regions, shading, seed=seed, look_index=k
                    )
                else:
                    name, _, _, opacities = paint_case(
                        work, path, bare, regions, shading, seed=seed, look_index=k
                    )
                cases.append((name, work / f"{name}.png", opacities))
            for name, png, opacities in cases:
                try:
                    # the decomposition only: a run already there is not extracted again
                    portrait = _run(png, work / name, config, None, device, detector)
                except MkdataError as exc:
                    skipped.append({"source_path": str(path), "case": name, "reason": str(exc)})
                    done += 1
                    continue
                albedo = portrait.layer("albedo")
                if opacities is None:
                    coverage, photo_bare = torch.zeros_like(albedo), None
                else:
                    coverage = uv_map(portrait, np.stack([opacities[p] for p in PRODUCTS], -1))
                    photo_bare = photo_bare_albedo(portrait, bare, _read_linear(png))
                examples.append(
                    CoverageExample(
                        albedo=albedo,
                        visibility=portrait.layer("visibility")[0],
                        coverage=coverage,
                        face=path.stem,
                        painted=opacities is not None,
                        photo_bare=photo_bare,
                    )
                )
                done += 1
                if progress is not None:
                    progress(done, total, name)
    about = {
        "folder": str(folder),
        "pipeline": config.name,
        "looks_per_face": looks,
        "painter": painter,
        "look_seed": seed,
        "skipped": len(skipped),
    }
    return examples, about


def mixed_examples(
    folder: Path,
    work: Path,
    painters: list[tuple[str, int, int]],
    *,
    config,
    limit: int | None = None,
    device: str = "cpu",
    progress=None,
) -> tuple[list[CoverageExample], dict]:
    """:func:`painted_examples` of each ``(painter, looks, seed)`` in turn on the same faces and
    work folder; each bare face is kept once (from the first painter). ``progress(done, total,
    name)`` counts the runs of all painters."""
    examples, records = [], []
    runs = [0]
    total = sum(looks + 1 for _, looks, _ in painters) * len(bare_portraits(folder)[:limit])

    def step(done, _total, name):
        if progress is not None:
            progress(runs[0] + done, total, name)

    for k, (painter, looks, seed) in enumerate(painters):
        found, about = painted_examples(
            folder,
            work,
            config=config,
            looks=looks,
            seed=seed,
            painter=painter,
            limit=limit,
            device=device,
            progress=step,
        )
        runs[0] += (looks + 1) * len(bare_portraits(folder)[:limit])
        examples += [e for e in found if e.painted or k == 0]
        records.append(about)
    about = dict(records[0])
    about["painters"] = [
        {k: r[k] for k in ("painter", "looks_per_face", "look_seed")} for r in records
    ]
    if len(records) > 1:
        about.update(
            painter="+".join(r["painter"] for r in records),
            looks_per_face=sum(r["looks_per_face"] for r in records),
            skipped=max(r["skipped"] for r in records),
        )
        about.pop("look_seed")
    return examples, about


def collection_examples(
    folders: list[Path],
    work: Path,
    painters: list[tuple[str, int, int]],
    *,
    config,
    limit: int | None = None,
    device: str = "cpu",
    progress=None,
) -> tuple[list[CoverageExample], dict]:
    """:func:`mixed_examples` of one or more folders of bare portraits (``mkdata train coverage
    A B``), joined into one training set. One folder works in ``work`` itself; with several,
    folder ``k`` works in ``work/k-NAME/`` and its faces are named ``k-NAME/STEM``, so that two
    collections with a file name in common stay two faces. ``limit`` applies to each folder;
    ``about`` records each folder's own record under ``collections``."""
    from dataclasses import replace

    folders = [Path(f) for f in folders]
    seen = set()
    for folder in folders:
        key = folder.resolve()
        if key in seen:
            raise MkdataError("folder given twice", folder)
        seen.add(key)
    if len(folders) == 1:
        examples, about = mixed_examples(
            folders[0], work, painters, config=config, limit=limit, device=device, progress=progress
        )
        return _found(examples, about, folders[0])
    per_face = sum(looks + 1 for _, looks, _ in painters)
    counts = [len(bare_portraits(f)[:limit]) * per_face for f in folders]
    total = sum(counts)
    examples, records = [], []
    for k, folder in enumerate(folders):
        tag = f"{k}-{folder.name}"
        before = sum(counts[:k])

        def step(done, _total, name, before=before, tag=tag):
            if progress is not None:
                progress(before + done, total, f"{tag}/{name}")

        found, about = mixed_examples(
            folder,
            work / tag,
            painters,
            config=config,
            limit=limit,
            device=device,
            progress=step,
        )
        examples += [replace(e, face=f"{tag}/{e.face}") for e in found]
        records.append(about)
    about = {
        **{k: v for k, v in records[0].items() if k != "folder"},
        "folder": ", ".join(str(f) for f in folders),
        "collections": records,
        "skipped": sum(r["skipped"] for r in records),
    }
    return _found(examples, about, ", ".join(str(f) for f in folders))


def _found(examples: list, about: dict, where) -> tuple[list, dict]:
    """The examples, or a one-line error where no portrait gave one."""
    if not examples:
        raise MkdataError(
            f"no portrait here could be painted and run ({about['skipped']} runs skipped: no "
            "face found, or a file that cannot be read; mkdata run PORTRAIT says which)",
            where,
        )
    return examples, about
