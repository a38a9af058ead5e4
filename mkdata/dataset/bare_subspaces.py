"""A dataset's own bare-skin subspaces, for the default extractor of ``mkdata build``.

With ``--extractor prior:dataset`` (the default of ``mkdata build``) the prior extractor's bare
skin comes from a subspace fitted on the refined albedos of the dataset's own non-makeup faces
(paper Sec. 3.3: "a bare-skin subspace fitted from non-makeup albedos when a dataset gives them").

No face is explained by a subspace that saw it. The non-makeup faces are dealt into ``folds``
balanced folds (in the order of the sha256 of their ids, so the split is stable); the faces of
fold j are extracted with the subspace fitted on all the others (``heldout<j>``), and every other
face (makeup, unlabelled) with the subspace fitted on all of them (``full``). So the dataset's own
false-makeup figures are held-out figures, and each held-out subspace sees (folds - 1) / folds of
the faces.

Each subspace is an ``albedo`` :class:`~mkdata.model.makeup_model.MakeupModel` (the format of
``mkdata model fit``) in ``DATASET/models/bare-<part>-<digest>.npz``; the digest is that of the
ids, input hashes and decomposition hashes of the faces it was fitted on, its number of components
and UV space, so a rerun on
unchanged data fits nothing and re-extracts nothing.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path

from mkdata.errors import ConfigError

DATASET_SPEC = "prior:dataset"
MODELS_DIR = "models"
MIN_FACES = 10
COMPONENTS = 20
FOLDS = 5
FLIP = True
VERSION = 1


@dataclass(frozen=True)
class Assignment:
    """The extractor one sample gets: ``spec`` for :func:`~mkdata.steps.extract.load_extractor`
    and ``identity``, what its catalog row records."""

    spec: str
    identity: str


@dataclass(frozen=True)
class SubspacePlan:
    """Attributes:
    assignments: sample id -> :class:`Assignment`.
    record: what the manifest records (faces, components, files, or why there is none).
    files: the model files in use (relative to the dataset).
    """

    assignments: dict
    record: dict
    files: tuple = field(default_factory=tuple)


def bare_folds(ids, folds: int = FOLDS) -> dict[str, int]:
    """Sample id -> fold in 0 .. folds - 1: ids sorted by their sha256 and dealt out in turn."""
    order = sorted(ids, key=lambda i: hashlib.sha256(str(i).encode()).hexdigest())
    return {sample_id: n % folds for n, sample_id in enumerate(order)}


def _digest(rows: list[dict], components: int, uv_size: int, uv_layout: str, flip: bool) -> str:
    payload = json.dumps(
        {
            "version": VERSION,
            "components": components,
            "uv_size": uv_size,
            "uv_layout": uv_layout,
            "flip": flip,
            "faces": sorted((r["id"], r["input_sha256"], r["build_hash"]) for r in rows),
        }
    )
    return hashlib.sha256(payload.encode()).hexdigest()[:16]


def plan_subspaces(
    dataset: str | Path,
    rows: list[dict],
    *,
    components: int = COMPONENTS,
    min_faces: int = MIN_FACES,
    folds: int = FOLDS,
    flip: bool = FLIP,
    models_root: str | Path | None = None,
    spec_root: str | None = None,
) -> SubspacePlan:
    """Fit (or reuse) the subspaces for the ok ``rows`` of a dataset and assign one to each row.

    The model files live in ``models_root/models/`` (default: the dataset folder); the specs the
    rows get name them under ``spec_root`` (default: ``models_root``; a URL for a dataset on an
    object store, whose workers download them).

    Fewer than ``min_faces`` (at least 4) ok non-makeup rows: every row gets the plain prior, and
    the record says why. ``flip``: also fit the mirrored faces (the layout is symmetric). Each
    subspace has at most ``components`` components and at most half as many as it has faces
    (more memorises single faces: measured in the README, "Makeup").
    """
    from mkdata.dataset.model_fit import fit_dataset

    if folds < 2:
        raise ConfigError(f"the bare-skin subspaces need at least 2 folds, got {folds}")
    min_faces = max(4, min_faces)
    models_root = Path(dataset if models_root is None else models_root)
    spec_root = str(models_root) if spec_root is None else str(spec_root).rstrip("/")
    ok = [r for r in rows if r.get("status") == "ok"]
    bare = [r for r in ok if r.get("label") == "non-makeup"]
    if len(bare) < min_faces:
        plain = Assignment("prior", "prior")
        return SubspacePlan(
            {r["id"]: plain for r in ok},
            {
                "faces": len(bare),
                "used": False,
                "reason": f"{len(bare)} ok non-makeup faces, fewer than {min_faces}",
            },
        )
    layouts = {r["uv_layout"] for r in ok}
    sizes = {int(r["uv_size"]) for r in ok}
    if len(layouts) != 1 or len(sizes) != 1:
        raise ConfigError(
            f"ok samples are in several UV spaces or sizes ({sorted(layouts)}, {sorted(sizes)})",
            dataset,
        )
    uv_layout, uv_size = layouts.pop(), sizes.pop()
    fold_of = bare_folds((r["id"] for r in bare), min(folds, len(bare) // 2))
    parts = {"full": bare}
    for j in sorted(set(fold_of.values())):
        parts[f"heldout{j}"] = [r for r in bare if fold_of[r["id"]] != j]
    folder = models_root / MODELS_DIR
    folder.mkdir(parents=True, exist_ok=True)
    # the folds overlap: read each face once when they all fit in memory (1 GiB), else stream
    cache = {} if len(bare) * 3 * uv_size**2 * 4 <= 2**30 else None
    assign_part, record_parts = {}, {}
    for part, members in parts.items():
        k = max(1, min(components, len(members) // 2))
        identity = f"{DATASET_SPEC}/{part}:{_digest(members, k, uv_size, uv_layout, flip)}"
        file = model_file(identity)
        path = models_root / file
        if not path.is_file():
            model = fit_dataset(
                dataset,
                kind="albedo",
                where="label == 'non-makeup'",
                ids=[r["id"] for r in members],
                holdout=0,
                n_components=k,
                augment_flip=flip,
                with_base=False,
                cache=cache,
            )
            model.meta["bare_subspace"] = {"part": part, "identity": identity}
            model.save(path)  # atomic
        assign_part[part] = Assignment(f"prior:{spec_root}/{file}", identity)
        record_parts[part] = {
            "file": file,
            "identity": identity,
            "faces": len(members),
            "components": k,
        }
    assignments = {}
    for r in ok:
        fold = fold_of.get(r["id"])
        # a non-makeup face gets the subspace fitted without its fold
        assignments[r["id"]] = assign_part["full" if fold is None else f"heldout{fold}"]
    record = {
        "faces": len(bare),
        "used": True,
        "folds": len(parts) - 1,
        "flip": flip,
        "parts": record_parts,
        "rule": "non-makeup faces of fold j: heldout<j>, fitted on the other folds; every other "
        "face: full",
    }
    return SubspacePlan(assignments, record, tuple(p["file"] for p in record_parts.values()))


def current_full(
    dataset: str | Path, record: dict | None, spec_root: str | None = None
) -> Assignment | None:
    """The ``full`` subspace of a dataset's last plan (its manifest's ``bare_subspace``), when its
    file is still there (in the folder ``dataset``, or the local copy of a remote dataset's
    models, named under ``spec_root``): a new makeup face can be extracted with it at once (it is
    what the next plan gives it unless the non-makeup faces changed)."""
    part = ((record or {}).get("parts") or {}).get("full") if (record or {}).get("used") else None
    if not part or "identity" not in part or not (Path(dataset) / part["file"]).is_file():
        return None
    root = str(dataset) if spec_root is None else spec_root.rstrip("/")
    return Assignment(f"prior:{root}/{part['file']}", part["identity"])


def dataset_subspace(dataset: str | Path) -> Path:
    """The ``full`` subspace file of a built dataset (fitted on all its ok non-makeup faces), for
    ``--extractor prior:DATASET`` on portraits outside it.

    Raises:
        ConfigError: ``dataset`` is not a dataset of ``mkdata build``, or it has no subspace (too
            few non-makeup faces, or built with another extractor); the message says which.
    """
    dataset = Path(dataset)
    path = dataset / "dataset.json"
    try:
        manifest = json.loads(path.read_text())
    except FileNotFoundError:
        raise ConfigError("not a dataset of mkdata build (no dataset.json)", dataset) from None
    except ValueError as exc:
        raise ConfigError(f"dataset.json is not valid JSON ({exc})", path) from exc
    record = manifest.get("bare_subspace") or {}
    part = (record.get("parts") or {}).get("full") if record.get("used") else None
    if not part:
        why = record.get("reason") or "it was built without --extractor prior:dataset"
        raise ConfigError(f"dataset has no bare-skin subspace ({why})", dataset)
    if not (dataset / part["file"]).is_file():
        raise ConfigError(
            f"the dataset's bare-skin subspace {part['file']} is gone (run mkdata build again)",
            dataset,
        )
    return dataset / part["file"]


def model_file(identity: str) -> str | None:
    """The model file (relative to the dataset) behind a row's extractor identity
    ``prior:dataset/<part>:<digest>``; None for any other extractor."""
    if not str(identity).startswith(DATASET_SPEC + "/"):
        return None
    part, digest = str(identity).removeprefix(DATASET_SPEC + "/").split(":", 1)
    return f"{MODELS_DIR}/bare-{part}-{digest}.npz"


def recorded_spec(dataset: str | Path, identity: str) -> str:
    """The extractor spec that reproduces a row's extractor: ``prior``, or ``prior:FILE`` of one of
    the dataset's subspaces.

    Raises:
        ConfigError: any other identity (a checkpoint is recorded by name and hash, not by path).
    """
    if identity == "prior":
        return "prior"
    file = model_file(identity)
    if file is None:
        raise ConfigError(
            f"extractor {identity!r} is not the prior or one of the dataset's subspaces: give it "
            "by path"
        )
    path = Path(dataset) / file
    if not path.is_file():
        raise ConfigError(
            f"the subspace of extractor {identity!r} is gone (rebuild the dataset)", path
        )
    return f"prior:{path}"


def remove_unused_models(dataset: str | Path, keep) -> None:
    """Delete ``DATASET/models/bare-*.npz`` files not in ``keep`` (paths relative to the
    dataset)."""
    dataset = Path(dataset)
    keep = {str(k) for k in keep}
    for path in (dataset / MODELS_DIR).glob("bare-*.npz"):
        if str(path.relative_to(dataset)) not in keep:
            path.unlink(missing_ok=True)


def resolve_extractor_spec(spec: str) -> str:
    """``prior:DATASET`` (a folder) -> ``prior:FILE`` of that dataset's ``full`` bare-skin
    subspace; every other spec as it is."""
    if (
        spec.startswith("prior:")
        and spec != "prior:dataset"
        and Path(spec.removeprefix("prior:")).is_dir()
    ):
        return f"prior:{dataset_subspace(spec.removeprefix('prior:'))}"
    return spec
