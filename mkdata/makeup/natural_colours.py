"""Natural colours of bare faces: what the prior extractor compares a face against.

Every number the default extractor uses to tell makeup from a bare face's own colour is a
statistic of bare faces measured by :func:`measure_natural_colours` (``mkdata train prior``) on a
collection of refined albedos, and stored as JSON. The one shipped with mkdata
(``mkdata/makeup/data/natural-colours.json``) records the collection it was measured on; the
extraction figures in the docs are measured on other collections.

The statistics, all of log-ratios log(D / F) of the albedo D against the bare-skin field F of the
extractor (a smooth skin tone fitted to the face's bare-skin regions, lips and cheeks left out):

- lips: per texel (``lip_log_mean`` / ``lip_log_sd``: the natural lip colour over the skin tone,
  the mean is the prior's lip ratio) and per face (``lip_test``: mean and covariance across faces
  of the lips' mean log(D / B_p), B_p the prior with the natural lip colour);
- cheeks: the same per face (``cheek_log_mean``, the natural cheek colour over the field from the
  surrounding skin, and ``cheek_test``), each cheek one sample;
- eye surrounds: the natural colour of eye sockets over the skin tone (``eye_log_mean``, per face
  the median over the texels, mean across faces; the prior's eye ratio) and the chromaticity of
  the log-ratio (luminance removed), per texel (``eye_chroma_mean`` / ``eye_chroma_sd``,
  between- and within-face spread together).
"""

from __future__ import annotations

import functools
import json
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path

import numpy as np
import torch

from mkdata.errors import ConfigError

FORMAT = "mkdata-natural-colours-v1"
Vec3 = tuple[float, float, float]
Cov3 = tuple[Vec3, Vec3, Vec3]


@dataclass(frozen=True)
class NaturalColours:
    """Statistics of bare faces (see the module docstring). ``source`` names the faces."""

    lip_log_mean: Vec3
    lip_log_sd: Vec3
    lip_test_mean: Vec3
    lip_test_cov: Cov3
    cheek_log_mean: Vec3
    cheek_test_mean: Vec3
    cheek_test_cov: Cov3
    eye_chroma_mean: Vec3
    eye_chroma_sd: Vec3
    eye_log_mean: Vec3 = (0.0, 0.0, 0.0)
    faces: int = 0
    source: str = ""
    extra: dict = field(default_factory=dict)

    @property
    def lip_ratio(self) -> Vec3:
        return tuple(float(np.exp(v)) for v in self.lip_log_mean)

    @property
    def eye_ratio(self) -> Vec3:
        return tuple(float(np.exp(v)) for v in self.eye_log_mean)

    @property
    def cheek_ratio(self) -> Vec3:
        return tuple(float(np.exp(v)) for v in self.cheek_log_mean)

    def to_json(self) -> str:
        return json.dumps({"format": FORMAT, **asdict(self)}, indent=1)

    def save(self, path: str | Path) -> Path:
        path = Path(path)
        tmp = path.with_name(f".{path.name}.tmp")
        tmp.write_text(self.to_json())
        tmp.replace(path)
        return path

    @classmethod
    def load(cls, path: str | Path) -> NaturalColours:
        path = Path(path)
        try:
            data = json.loads(path.read_text())
        except (OSError, UnicodeDecodeError, ValueError) as exc:
            raise ConfigError(f"not a natural-colours JSON file ({exc})", path) from exc
        if not isinstance(data, dict) or data.get("format") != FORMAT:
            raise ConfigError(f"not a natural-colours file (format {FORMAT!r} expected)", path)
        data.pop("format")
        return cls.from_dict(data, path)

    @classmethod
    def from_dict(cls, data: dict, where: str | Path | None = None) -> NaturalColours:
        """The statistics from the fields of :func:`dataclasses.asdict` (the JSON file's, or a
        coverage checkpoint's); ``where`` names the file in the error of a bad one."""
        if not isinstance(data, dict):
            raise ConfigError(f"bad natural colours (a {type(data).__name__}, not a table)", where)
        try:
            made = cls(
                **{
                    k: _tuples(v) if k not in ("faces", "source", "extra") else v
                    for k, v in data.items()
                }
            )
            for f in fields(made):
                if f.name in ("faces", "source", "extra"):
                    continue
                values = np.asarray(getattr(made, f.name), dtype=np.float64)
                if f.name.endswith("_cov") and values.shape != (3, 3):
                    raise ValueError(f"{f.name} is not 3 x 3")
                if not f.name.endswith("_cov") and values.shape != (3,):
                    raise ValueError(f"{f.name} is not a 3-vector")
                if not np.isfinite(values).all():
                    raise ValueError(f"{f.name} is not finite")
            for name in ("lip_test_cov", "cheek_test_cov"):
                # symmetric with no negative variance (the file's rounding may leave a measured
                # near-singular one a little indefinite, so the eigenvalues are not tested)
                cov = np.asarray(getattr(made, name), dtype=np.float64)
                if not np.allclose(cov, cov.T) or np.diag(cov).min() < 0:
                    raise ValueError(f"{name} is not a covariance (symmetric, variances >= 0)")
            for name in ("lip_log_sd", "eye_chroma_sd"):
                if min(getattr(made, name)) < 0:
                    raise ValueError(f"{name} has a negative spread")
        except (TypeError, ValueError) as exc:
            raise ConfigError(f"bad natural colours ({exc})", where) from exc
        return made


def _tuples(value):
    return tuple(_tuples(v) for v in value) if isinstance(value, (list, tuple)) else float(value)


#: the statistics shipped with mkdata (``source`` in the file names the faces they saw)
SHIPPED_FILE = Path(__file__).with_name("data") / "natural-colours.json"


@functools.lru_cache(maxsize=1)
def default_natural_colours() -> NaturalColours:
    """The statistics shipped with mkdata (:data:`SHIPPED_FILE`)."""
    return NaturalColours.load(SHIPPED_FILE)


def region_log_ratio(
    albedo: torch.Tensor, reference: torch.Tensor, mask: torch.Tensor
) -> torch.Tensor:
    """Median over the texels of ``mask`` of log(D / reference) per channel, (3,): the median
    keeps teeth, tongue and specks of the inner mouth in the lip region from moving it."""
    ratio = torch.log(albedo[:, mask].clamp(min=1e-3)) - torch.log(
        reference[:, mask].clamp(min=1e-3)
    )
    return ratio.median(1).values


def mahalanobis(x: torch.Tensor, mean: Vec3, cov: Cov3) -> float:
    d = x.double().cpu() - torch.tensor(mean, dtype=torch.float64)
    return float(torch.sqrt(d @ torch.linalg.solve(torch.tensor(cov, dtype=torch.float64), d)))
