"""Pipeline presets (``pipelines/*.toml``): loading, validation and the config hash.

A preset is looked up by name (``preview``, ``eg2023``) or given as a TOML file; a file may set
``base = "preview"`` and override only some keys. The *resolved* config (every key with its value)
is hashed so that datasets can tell whether a sample was built with the same settings.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import asdict, dataclass, fields
from pathlib import Path

from mkdata.errors import ConfigError, check_number
from mkdata.resources import preset_names, read_toml, resource_dir
from mkdata.settings import (
    CoarseSettings,
    DetectSettings,
    MeshMaskSettings,
    RefineSettings,
    UnwrapSettings,
)
from mkdata.uv.layout import SUPPORTED_UV_SIZES

__all__ = ["DetectSettings", "PipelineConfig", "load_pipeline", "preset_names"]


@dataclass(frozen=True)
class PipelineConfig:
    """A resolved pipeline preset.

    Attributes:
        name: preset name.
        uv_size: texture size N of every UV map.
        subdivision: Loop subdivision levels of the mesh (smoother normals).
        detect, unwrap, mask: per-step settings.
        source: where it was loaded from.
    """

    name: str
    uv_size: int
    subdivision: int
    detect: DetectSettings
    unwrap: UnwrapSettings
    mask: MeshMaskSettings
    coarse: CoarseSettings = CoarseSettings()
    refine: RefineSettings = RefineSettings()
    completer: str = "mirror"
    source: str = ""

    def resolved(self) -> dict:
        """Every setting as plain data (without ``source``)."""
        data = asdict(self)
        data.pop("source")
        return data

    def hashed(self) -> dict:
        """:meth:`resolved` less the settings of :data:`HASH_NEUTRAL` that hold their neutral
        value: what the config hash and a dataset's build hash are computed from."""
        data = self.resolved()
        for section, neutral in HASH_NEUTRAL.items():
            for key, value in neutral.items():
                if data[section].get(key) == value:
                    del data[section][key]
        return data

    @property
    def config_hash(self) -> str:
        """sha256 of the canonical JSON of :meth:`hashed`, first 16 hex digits."""
        text = json.dumps(self.hashed(), sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    def with_overrides(self, *, uv_size: int | None = None) -> PipelineConfig:
        if uv_size is None or uv_size == self.uv_size:
            return self
        _check_uv_size(uv_size, "", name="--uv-size")  # the option's value, not the preset's
        # the refinement schedule follows the texture size: its last stage is the output size
        stages = tuple((min(size, uv_size), its) for size, its in self.refine.stages[:-1])
        stages += ((uv_size, self.refine.stages[-1][1]),)
        refine = RefineSettings(
            **{
                **{f.name: getattr(self.refine, f.name) for f in fields(self.refine)},
                "stages": stages,
            }
        )
        values = {f.name: getattr(self, f.name) for f in fields(self)}
        return PipelineConfig(**{**values, "uv_size": uv_size, "refine": refine})


#: settings added after datasets had been built, at the value that computes what was computed
#: before them: left out of :attr:`PipelineConfig.config_hash` at that value, so that datasets and
#: cached runs made before a setting existed stay current (a preset that changes one gets a new
#: hash)
HASH_NEUTRAL = {
    "mask": {"texture_threshold": 0.0},
    "coarse": {"one_light_colour": False},
    "refine": {"one_light_colour": False},
}


def _check_uv_size(size: int, source: str, name: str = "uv_size") -> None:
    """``name`` says what set it: a preset's ``uv_size`` (``source`` its file) or an option."""
    if size not in SUPPORTED_UV_SIZES:
        raise ConfigError(f"{name} must be one of {SUPPORTED_UV_SIZES}, got {size}", source or None)


#: the range of each number a preset may set, beyond being finite (``check_number``'s bounds);
#: ``w_*`` weights are >= 0 and the rest of the numbers only finite
_RANGES = {
    "detect": {
        "min_face_px": {"at_least": 1},
        "max_faces": {"at_least": 1},
        "max_outside": {"at_least": 0, "at_most": 1},
    },
    "unwrap": {
        "cos_min": {"at_least": 0, "below": 1},
        "cos_full": {"above": 0, "at_most": 1},
        "depth_tolerance": {"at_least": 0},
        "mask_erode_px": {"at_least": 0},
    },
    "mask": {
        "threshold": {"above": 0},
        "dark_ratio": {"at_least": 0, "at_most": 1},
        "min_blob_px": {"at_least": 0},
        "texture_threshold": {"at_least": 0},
    },
    "coarse": {
        "fit_size": {"at_least": 8, "at_most": 1024},
        "iterations": {"at_least": 1},
        "lr": {"above": 0},
        "shininess_init": {"above": 0},
        "min_shininess": {"above": 0},
        "max_direction_offset": {"at_least": 0},
    },
    "refine": {
        "lr": {"above": 0},
        "lr_decay": {"above": 0, "at_most": 1},
        "blur_kernel": {"at_least": 1},
        "blur_sigma": {"above": 0},
    },
}


#: whole numbers that must be odd
_ODD = {("refine", "blur_kernel")}


def _check_value(cls, name: str, key: str, value, source: str) -> None:
    """A preset's number: the type of the setting's default (a whole number where an int is
    wanted; true/false only where a bool is), finite, within ``_RANGES``."""
    default = next(f.default for f in fields(cls) if f.name == key)
    what = f"[{name}] {key}"
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise ConfigError(f"{what} must be true or false, got {value!r}", source)
        return
    if not isinstance(default, (int, float)):
        return
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(f"{what} must be a number, got {value!r}", source)
    if isinstance(default, int) and not isinstance(value, int):
        raise ConfigError(f"{what} must be a whole number, got {value!r}", source)
    bounds = _RANGES.get(name, {}).get(key, {"at_least": 0} if key.startswith("w_") else {})
    try:
        check_number(what, value, **bounds)
    except ConfigError as error:
        raise ConfigError(str(error), source) from None
    if (name, key) in _ODD and value % 2 == 0:
        raise ConfigError(f"{what} must be odd (a kernel centred on a texel), got {value}", source)


def _section(cls, table: dict, name: str, source: str, rename: dict | None = None):
    rename = rename or {}
    known = {f.name for f in fields(cls)}
    values = {}
    for key, value in table.items():
        key = rename.get(key, key)
        if key not in known:
            raise ConfigError(f"unknown key {key!r} in [{name}] (known: {sorted(known)})", source)
        _check_value(cls, name, key, value, source)
        values[key] = value
    try:
        return cls(**values)
    except TypeError as exc:
        raise ConfigError(f"[{name}]: {exc}", source) from exc


def _raw(name_or_path: str | Path, depth: int = 0) -> tuple[dict, str]:
    if depth > 4:
        raise ConfigError("preset 'base' chain is too deep", name_or_path)
    path = Path(name_or_path)
    if path.suffix != ".toml":
        path = resource_dir("pipelines") / f"{name_or_path}.toml"
        if not path.is_file():
            raise ConfigError(
                f"unknown pipeline preset {str(name_or_path)!r}; known: {', '.join(preset_names())}"
            )
    elif not path.is_file():
        raise ConfigError("no such pipeline file", path)
    data = read_toml(path)
    base = data.pop("base", None)
    if base is None:
        return data, str(path)
    merged, _ = _raw(base, depth + 1)
    for key, value in data.items():
        if isinstance(value, dict):
            merged[key] = {**merged.get(key, {}), **value}
        else:
            merged[key] = value
    return merged, str(path)


def load_pipeline(name_or_path: str | Path = "preview") -> PipelineConfig:
    """Load and validate a pipeline preset by name or TOML path."""
    data, source = _raw(name_or_path)
    allowed = {"name", "description", "detect", "unwrap", "mask", "coarse", "completion", "refine"}
    extra = set(data) - allowed
    if extra:
        raise ConfigError(f"unknown top-level keys {sorted(extra)}", source)
    unwrap_table = dict(data.get("unwrap", {}))
    uv_size = int(unwrap_table.pop("uv_size", 256))
    subdivision = int(unwrap_table.pop("subdivision", 0))
    _check_uv_size(uv_size, source)
    if not 0 <= subdivision <= 3:
        raise ConfigError(f"subdivision must be 0-3, got {subdivision}", source)
    return PipelineConfig(
        name=str(data.get("name", Path(source).stem)),
        uv_size=uv_size,
        subdivision=subdivision,
        detect=_section(DetectSettings, data.get("detect", {}), "detect", source),
        unwrap=_section(UnwrapSettings, unwrap_table, "unwrap", source),
        mask=_section(
            MeshMaskSettings,
            data.get("mask", {}),
            "mask",
            source,
            rename={"outlier_threshold": "threshold"},
        ),
        coarse=_section(CoarseSettings, data.get("coarse", {}), "coarse", source),
        refine=_refine(data.get("refine", {}), uv_size, source),
        completer=str(data.get("completion", {}).get("method", "mirror")),
        source=source,
    )


def _refine(table: dict, uv_size: int, source: str) -> RefineSettings:
    table = dict(table)
    stages = table.pop("stages", [[uv_size, 500]])
    try:
        stages = tuple((int(size), int(its)) for size, its in stages)
    except (TypeError, ValueError) as exc:
        raise ConfigError(
            f"[refine] stages must be [[size, iterations], ...] ({exc})", source
        ) from exc
    if not stages or stages[-1][0] != uv_size:
        raise ConfigError(
            f"[refine] the last stage must be at uv_size {uv_size}, got {stages}", source
        )
    if any(not 8 <= size <= uv_size or its < 0 for size, its in stages):
        raise ConfigError(
            f"[refine] stage sizes must be 8 to uv_size and iterations >= 0: {stages}", source
        )
    stage_lr = table.pop("stage_lr", ())
    if not isinstance(stage_lr, (list, tuple)) or not all(
        isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) and x > 0
        for x in stage_lr
    ):
        raise ConfigError(f"[refine] stage_lr must be numbers > 0, got {stage_lr!r}", source)
    stage_lr = tuple(float(x) for x in stage_lr)
    if stage_lr and len(stage_lr) != len(stages):
        raise ConfigError(
            f"[refine] stage_lr needs one value per stage ({len(stages)}), got {len(stage_lr)}",
            source,
        )
    settings = _section(RefineSettings, table, "refine", source)
    values = {f.name: getattr(settings, f.name) for f in fields(settings)}
    return RefineSettings(**{**values, "stages": stages, "stage_lr": stage_lr})
