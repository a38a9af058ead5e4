"""Layout recipes of image collections (``catalog/*.toml``): where images, masks, labels and splits
are.

A recipe is data, not code: a user describes a new layout in a TOML file of the same keys and
passes its path as ``--layout FILE.toml``.

Keys: ``name``, ``description``, ``citation``; ``images`` (folder of the images, relative to the
source root), ``masks`` (folder of the label maps mirroring ``images``, or empty); ``labels``
(label order of the masks: a name from ``catalog/labels``, ``auto`` to pick from
``label_candidates`` by the largest label index in the masks, or ``none``); ``mask_suffixes``;
``labels_csv`` (optional CSV ``path,label[,split]``); ``[classes]`` (first folder under
``images`` -> label); ``[splits]`` (split -> list of files of relative image paths);
``[detect]`` (``require``: folders that identify the layout; ``extensions``: typical image
extensions).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from mkdata.errors import ConfigError
from mkdata.io.images import IMAGE_EXTENSIONS
from mkdata.resources import read_toml, resource_dir

#: The labels a sample can have.
LABELS = ("makeup", "non-makeup", "unknown")


@dataclass(frozen=True)
class LayoutRecipe:
    """A source layout recipe (see the module docstring for the keys)."""

    name: str
    description: str = ""
    citation: str = ""
    images: str = "."
    masks: str = ""
    labels: str = "none"
    label_candidates: tuple[str, ...] = ()
    mask_suffixes: tuple[str, ...] = (".png",)
    labels_csv: str = ""
    classes: dict = field(default_factory=dict)
    splits: dict = field(default_factory=dict)
    require: tuple[str, ...] = ()
    extensions: tuple[str, ...] = ()
    source: str = ""

    def to_dict(self) -> dict:
        return {
            "name": self.name,
            "description": self.description,
            "citation": self.citation,
            "images": self.images,
            "masks": self.masks,
            "labels": self.labels,
            "label_candidates": list(self.label_candidates),
            "mask_suffixes": list(self.mask_suffixes),
            "labels_csv": self.labels_csv,
            "classes": dict(self.classes),
            "splits": {k: list(v) for k, v in self.splits.items()},
            "require": list(self.require),
            "extensions": list(self.extensions),
            "source": self.source,
        }


def recipe_names() -> list[str]:
    return sorted(p.stem for p in resource_dir("catalog").glob("*.toml"))


def load_recipe(name_or_path: str | Path) -> LayoutRecipe:
    """A recipe by name (``mt``, ``ladn``, ``celebamask-hq``, ``folder``) or from a TOML file."""
    path = Path(name_or_path)
    if path.suffix != ".toml":
        path = resource_dir("catalog") / f"{name_or_path}.toml"
        if not path.is_file():
            raise ConfigError(
                f"unknown layout {str(name_or_path)!r}; known: auto, {', '.join(recipe_names())}, "
                "or a FILE.toml"
            )
    elif not path.is_file():
        raise ConfigError("no such layout recipe", path)
    data = read_toml(path)
    _check_recipe_types(data, path)
    detect = data.get("detect", {})
    try:
        recipe = LayoutRecipe(
            name=str(data.get("name", path.stem)),
            description=str(data.get("description", "")),
            citation=str(data.get("citation", "")),
            images=str(data.get("images", ".")),
            masks=str(data.get("masks", "")),
            labels=str(data.get("labels", "none")),
            label_candidates=tuple(data.get("label_candidates", ())),
            mask_suffixes=tuple(data.get("mask_suffixes", (".png",))),
            labels_csv=str(data.get("labels_csv", "")),
            classes=dict(data.get("classes", {})),
            splits={str(k): tuple(v) for k, v in data.get("splits", {}).items()},
            require=tuple(detect.get("require", ())),
            extensions=tuple(e.lower() for e in detect.get("extensions", ())),
            source=str(path),
        )
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"malformed layout recipe ({exc})", path) from exc
    bad = [v for v in recipe.classes.values() if v not in LABELS]
    if bad:
        raise ConfigError(f"[classes] maps to unknown labels {bad}; use {', '.join(LABELS)}", path)
    if recipe.labels == "auto" and not recipe.label_candidates:
        raise ConfigError("labels = 'auto' needs label_candidates", path)
    from mkdata.masks import label_order_names  # here: mkdata.masks imports torch

    known = label_order_names()
    for name in (recipe.labels, *recipe.label_candidates):
        if name not in ("none", "auto") and not Path(name).suffix and name not in known:
            raise ConfigError(f"unknown label order {name!r}; known: {', '.join(known)}", path)
    return recipe


#: keys of a recipe that hold text, lists of text, and paths inside the source root
_TEXT = ("name", "description", "citation", "images", "masks", "labels", "labels_csv")
_LISTS = ("label_candidates", "mask_suffixes")
_PATHS = ("images", "masks", "labels_csv")


def _check_recipe_types(data: dict, path: Path) -> None:
    """One-line errors for a recipe's values of the wrong kind (a string where a list is
    wanted reads as its letters), and for paths that are absolute or climb out of the source
    root with ``..`` (the images folder is checked again against symlinks when scanned)."""

    def text_list(where: str, value) -> None:
        if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
            raise ConfigError(f"{where} must be a list of strings, got {value!r}", path)

    def inside(where: str, value: str) -> None:
        if value and (Path(value).is_absolute() or ".." in Path(value).parts):
            raise ConfigError(
                f"{where} must be a path inside the source (relative, no '..'), got {value!r}",
                path,
            )

    for key in _TEXT:
        if key in data and not isinstance(data[key], str):
            raise ConfigError(f"{key} must be a string, got {data[key]!r}", path)
    for key in _LISTS:
        if key in data:
            text_list(key, data[key])
    for key in _PATHS:
        inside(key, data.get(key, ""))
    for table in ("classes", "splits", "detect"):
        if not isinstance(data.get(table, {}), dict):
            raise ConfigError(f"[{table}] must be a table, got {data[table]!r}", path)
    for split, files in data.get("splits", {}).items():
        text_list(f"[splits] {split}", files)
        for file in files:
            inside(f"[splits] {split}", file)
    for key in ("require", "extensions"):
        if key in data.get("detect", {}):
            text_list(f"[detect] {key}", data["detect"][key])
    for folder in data.get("detect", {}).get("require", []):
        inside("[detect] require", folder)


def detect_layout(source: str | Path) -> LayoutRecipe:
    """The recipe whose ``[detect]`` folders all exist under ``source`` (ties broken by how many
    images have the recipe's typical extensions); ``folder`` when none matches."""
    source = Path(source)
    best, best_score = None, -1.0
    for name in recipe_names():
        recipe = load_recipe(name)
        if not recipe.require or not all((source / r).is_dir() for r in recipe.require):
            continue
        score = float(len(recipe.require))
        if recipe.extensions:
            images = [
                p
                for r in recipe.require
                for p in (source / r).iterdir()
                if p.suffix.lower() in IMAGE_EXTENSIONS
            ][:200]
            if images:
                score += sum(p.suffix.lower() in recipe.extensions for p in images) / len(images)
        if score > best_score:
            best, best_score = recipe, score
    return best or load_recipe("folder")
