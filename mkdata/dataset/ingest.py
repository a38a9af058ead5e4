"""Ingest: a source folder and its layout recipe -> the list of samples to build, and the problems.

Each image file becomes a :class:`Sample` with a stable id (the first 16 hex digits of the
sha256 of its bytes), so renaming or moving a collection does not change ids and the same
content under two names is built once (both names are recorded). Problems are reported, never
raised: images without masks, masks without images, duplicates, symlinks that point outside the
source root (refused: not read).
"""

from __future__ import annotations

import csv
import hashlib
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from PIL import Image

from mkdata.dataset.recipes import LABELS, LayoutRecipe, detect_layout, load_recipe
from mkdata.errors import ConfigError
from mkdata.io.files import mkdata_output
from mkdata.io.images import IMAGE_EXTENSIONS
from mkdata.masks import load_label_order


@dataclass(frozen=True)
class Sample:
    """One source image to build.

    Attributes:
        id: stable id from the content hash.
        source_path: path relative to the source root (POSIX separators).
        input_sha256: sha256 of the file.
        file_bytes: its size.
        label: makeup, non-makeup or unknown.
        split: train, test, ... or ``all``.
        mask_path: label map relative to the source root, or None (the mesh mask is used).
        mask_labels: label order of the mask.
        duplicate_paths: other relative paths with the same content.
    """

    id: str
    source_path: str
    input_sha256: str
    file_bytes: int
    label: str = "unknown"
    split: str = "all"
    mask_path: str | None = None
    mask_labels: str | None = None
    duplicate_paths: tuple[str, ...] = ()


#: how the build's summary and errors count each kind of ingest problem: (one, several)
PROBLEM_WORDS = {
    "image_without_mask": (
        "image without a label map (the mesh mask is used)",
        "images without a label map (the mesh mask is used)",
    ),
    "mask_without_image": ("label map without an image", "label maps without an image"),
    "duplicate": ("duplicate image (built once)", "duplicate images (built once)"),
    "unreadable": ("unreadable file", "unreadable files"),
    "bad_label": ("row with an unknown label", "rows with an unknown label"),
    "symlink_outside": ("link outside the source (refused)", "links outside the source (refused)"),
    "mkdata_output": (
        "folder of mkdata's own output (skipped)",
        "folders of mkdata's own output (skipped)",
    ),
}


def problem_count(kind: str, n: int) -> str:
    """'27 images without a label map (...)': ``n`` problems of ``kind`` in words."""
    one, several = PROBLEM_WORDS.get(kind, (kind.replace("_", " "),) * 2)
    return f"{n} {one if n == 1 else several}"


@dataclass(frozen=True)
class Problem:
    """Something about the source that is not a sample: ``kind`` and the path it is about."""

    kind: str
    path: str
    reason: str

    def to_dict(self) -> dict:
        return {"kind": self.kind, "path": self.path, "reason": self.reason}


@dataclass(frozen=True)
class Ingest:
    """The result of scanning a source."""

    source: Path
    recipe: LayoutRecipe
    samples: list[Sample]
    problems: list[Problem] = field(default_factory=list)

    def counts(self) -> dict:
        by_label = {label: sum(s.label == label for s in self.samples) for label in LABELS}
        kinds: dict[str, int] = {}
        for p in self.problems:
            kinds[p.kind] = kinds.get(p.kind, 0) + 1
        return {
            "samples": len(self.samples),
            "labels": by_label,
            "with_mask": sum(s.mask_path is not None for s in self.samples),
            "problems": kinds,
        }


def sha256_file(path: str | Path, chunk: int = 1 << 20) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        while block := handle.read(chunk):
            digest.update(block)
    return digest.hexdigest()


def _inside(path: Path, root: Path) -> bool:
    try:
        path.relative_to(root)
        return True
    except ValueError:
        return False


def _walk(
    root: Path,
    real_root: Path,
    problems: list[Problem],
    relative_to: Path,
    extensions,
    follow_links: bool = False,
) -> list[Path]:
    """Files under ``root`` with one of ``extensions``, following only symlinks that stay inside
    ``real_root`` (every symlink with ``follow_links``; a folder reached twice is walked once);
    hidden entries are skipped, and so are the folders of mkdata's own output below ``root``
    (:func:`mkdata_output`: a dataset built into its source would otherwise read its own
    thumbnails as new portraits at the next build)."""
    found: list[Path] = []
    seen_dirs: set[Path] = set()
    stack = [root]
    while stack:
        folder = stack.pop()
        real = folder.resolve()
        if real in seen_dirs:
            continue
        seen_dirs.add(real)
        try:
            entries = sorted(os.scandir(folder), key=lambda e: e.name)
        except OSError as exc:
            problems.append(
                Problem(
                    "unreadable",
                    str(folder.relative_to(relative_to)),
                    f"cannot list folder ({exc.strerror})",
                )
            )
            continue
        for entry in entries:
            if entry.name.startswith("."):
                continue
            path = Path(entry.path)
            rel = path.relative_to(relative_to).as_posix()
            if entry.is_symlink():
                target = path.resolve()
                if not follow_links and not _inside(target, real_root):
                    problems.append(
                        Problem(
                            "symlink_outside",
                            rel,
                            f"symlink to {target} points outside the source root: refused",
                        )
                    )
                    continue
                if not target.exists():
                    problems.append(Problem("unreadable", rel, "broken symlink"))
                    continue
            if entry.is_dir():
                marker = mkdata_output(path)
                if marker is not None:
                    problems.append(
                        Problem("mkdata_output", rel, f"mkdata's own output ({marker}): skipped")
                    )
                    continue
                stack.append(path)
            elif path.suffix.lower() in extensions:
                found.append(path)
    return sorted(found)


def _read_split_list(path: Path) -> list[str]:
    return [
        line.strip().replace("\\", "/")
        for line in path.read_text(errors="replace").splitlines()
        if line.strip()
    ]


def _split_lookup(source: Path, recipe: LayoutRecipe, problems: list[Problem]) -> dict[str, str]:
    """relative image path (to the images folder, to the source root, or the bare name) -> split."""
    table: dict[str, str] = {}
    for split, files in recipe.splits.items():
        for name in files:
            path = source / name
            if not path.is_file():
                continue
            for line in _read_split_list(path):
                key = line.split()[0]
                table.setdefault(key, split)
    return table


def _csv_labels(
    source: Path, recipe: LayoutRecipe, problems: list[Problem]
) -> dict[str, tuple[str, str | None]]:
    if not recipe.labels_csv:
        return {}
    path = source / recipe.labels_csv
    if not path.is_file():
        return {}
    out = {}
    with open(path, newline="") as handle:
        reader = csv.DictReader(handle)
        if (
            not reader.fieldnames
            or "path" not in reader.fieldnames
            or "label" not in reader.fieldnames
        ):
            raise ConfigError("labels CSV needs the columns path,label[,split]", path)
        for line, row in enumerate(reader, start=2):
            label = (row.get("label") or "unknown").strip()
            if label not in LABELS:
                problems.append(
                    Problem(
                        "bad_label",
                        f"{recipe.labels_csv}:{line}",
                        f"unknown label {label!r}; use {', '.join(LABELS)}",
                    )
                )
                label = "unknown"
            out[row["path"].strip().replace("\\", "/")] = (
                label,
                (row.get("split") or "").strip() or None,
            )
    return out


def _max_label(paths: list[Path]) -> int:
    top = 0
    for path in paths:
        try:
            with Image.open(path) as image:
                top = max(top, int(np.asarray(image).max(initial=0)))
        except Exception:  # noqa: BLE001 - an unreadable mask fails later with its own error
            continue
    return top


def _resolve_label_order(recipe: LayoutRecipe, masks: list[Path]) -> str | None:
    if recipe.labels == "none" or not masks:
        return None
    if recipe.labels != "auto":
        return recipe.labels
    top = _max_label(masks)
    for name in recipe.label_candidates:
        if len(load_label_order(name).classes) > top:
            return name
    raise ConfigError(
        f"masks have label index {top}, beyond every candidate order "
        f"{list(recipe.label_candidates)}"
    )


def scan_source(
    source: str | Path, layout: str | Path = "auto", *, follow_links: bool = False
) -> Ingest:
    """Scan ``source`` with a layout recipe (``auto`` detects it) and hash every image.

    Symlinks that lead out of the source (a file, a sub-folder, or the layout's images or masks
    folder) are refused and listed as problems, unless ``follow_links``: a source of links to
    files elsewhere that its user vouches for (``mkdata build --follow-links``).

    Raises:
        ConfigError: the source is not a folder, the recipe is bad, or its images folder is missing.
    """
    source = Path(source)
    if not source.is_dir():
        raise ConfigError("source is not a folder", source)
    recipe = detect_layout(source) if str(layout) == "auto" else load_recipe(layout)
    real_root = source.resolve()
    images_root = source / recipe.images
    if not images_root.is_dir():
        raise ConfigError(
            f"layout {recipe.name!r} expects an images folder {recipe.images!r}", source
        )
    relative = images_root.relative_to(source)
    for folder in (relative, *relative.parents):
        target = (source / folder).resolve()
        if not follow_links and not _inside(target, real_root):
            raise ConfigError(
                f"the images folder leads outside the source root ({source / folder} -> "
                f"{target}): refused (--follow-links follows it)",
                source,
            )
    problems: list[Problem] = []
    images = _walk(images_root, real_root, problems, source, IMAGE_EXTENSIONS, follow_links)
    masks_root = source / recipe.masks if recipe.masks else None
    masks: list[Path] = []
    if (
        masks_root is not None
        and masks_root.is_dir()
        and not follow_links
        and not _inside(masks_root.resolve(), real_root)
    ):
        problems.append(
            Problem(
                "symlink_outside",
                str(recipe.masks),
                f"masks folder leads to {masks_root.resolve()}, outside the source root: refused",
            )
        )
        masks_root = None
    if masks_root is not None and masks_root.is_dir():
        masks = _walk(
            masks_root, real_root, problems, source, tuple(recipe.mask_suffixes), follow_links
        )
        if masks_root.resolve() == images_root.resolve():
            masks = []
    mask_set = {m.resolve(): m for m in masks}
    label_order = _resolve_label_order(recipe, masks)
    splits = _split_lookup(source, recipe, problems)
    csv_labels = _csv_labels(source, recipe, problems)

    used_masks: set[Path] = set()
    by_hash: dict[str, list[tuple[Path, str, str, str | None]]] = {}
    for image in images:
        if masks_root is not None and image.resolve() in mask_set:
            continue
        rel_images = image.relative_to(images_root).as_posix()
        rel = image.relative_to(source).as_posix()
        head = rel_images.split("/")[0] if "/" in rel_images else ""
        label = recipe.classes.get(head, "unknown")
        split = splits.get(rel_images) or splits.get(rel) or splits.get(image.name) or "all"
        if rel in csv_labels or rel_images in csv_labels:
            csv_label, csv_split = csv_labels.get(rel) or csv_labels[rel_images]
            label = csv_label
            split = csv_split or split
        mask_rel = None
        if masks_root is not None:
            for suffix in recipe.mask_suffixes:
                candidate = (masks_root / rel_images).with_suffix(suffix)
                if candidate.resolve() in mask_set:
                    mask_rel = candidate.relative_to(source).as_posix()
                    used_masks.add(candidate.resolve())
                    break
            if mask_rel is None:
                problems.append(
                    Problem("image_without_mask", rel, "no label map: the mesh mask is used")
                )
        try:
            digest = sha256_file(image)
        except OSError as exc:
            problems.append(Problem("unreadable", rel, f"cannot read ({exc.strerror})"))
            continue
        by_hash.setdefault(digest, []).append((image, label, split, mask_rel))

    samples = []
    for digest, entries in by_hash.items():
        image, label, split, mask_rel = entries[0]
        rel = image.relative_to(source).as_posix()
        others = tuple(e[0].relative_to(source).as_posix() for e in entries[1:])
        for other in others:
            problems.append(Problem("duplicate", other, f"same content as {rel}: built once"))
        if mask_rel is None:
            mask_rel = next((e[3] for e in entries[1:] if e[3] is not None), None)
        samples.append(
            Sample(
                id=digest[:16],
                source_path=rel,
                input_sha256=digest,
                file_bytes=image.stat().st_size,
                label=label,
                split=split,
                mask_path=mask_rel,
                mask_labels=label_order if mask_rel else None,
                duplicate_paths=others,
            )
        )
    for mask in masks:
        if mask.resolve() not in used_masks:
            problems.append(
                Problem(
                    "mask_without_image",
                    mask.relative_to(source).as_posix(),
                    "label map without an image",
                )
            )
    samples.sort(key=lambda s: s.source_path)
    return Ingest(source=source, recipe=recipe, samples=samples, problems=problems)
