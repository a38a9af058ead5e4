"""The face setup: everything a portrait's pipeline depends on besides the portrait, resolved once.

A :class:`FaceSetup` holds the resolved pipeline config, the UV layout, the geometry backend's
spec and the albedo prior of the coarse step. The CLI (or a Python caller) builds it with
:func:`resolve_face_setup` and hands it down: ``run_portrait`` and the steps take it, and a
build sends it to its workers inside each task (it pickles), so no worker looks a preset, a
layout or a FLAME folder up again by name.

The geometry backend itself (MediaPipe's graph, a FLAME fitter) is a process resource, not data:
:meth:`FaceSetup.detector` makes one from the spec.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path

from mkdata.config import PipelineConfig, load_pipeline
from mkdata.errors import ConfigError
from mkdata.priors import AlbedoPrior
from mkdata.uv.layout import UVLayout, load_layout

FACE_MODELS = ("mediapipe", "flame")


@dataclass(frozen=True)
class GeometrySpec:
    """Which geometry backend detects a face.

    Attributes:
        face_model: ``mediapipe`` (FaceMesh's 468-vertex mesh) or ``flame`` (FLAME fitted to
            FaceMesh's landmarks; its UV layout is ``flame2020``).
        flame_dir: the folder of the FLAME files (``flame`` only), resolved to an absolute path.
    """

    face_model: str = "mediapipe"
    flame_dir: str | None = None

    def __post_init__(self) -> None:
        if self.face_model not in FACE_MODELS:
            raise ConfigError(f"--face-model must be mediapipe or flame, got {self.face_model!r}")
        if (self.face_model == "flame") != (self.flame_dir is not None):
            raise ConfigError(
                "--face-model flame goes with --flame-dir DIR (and mediapipe without it; "
                "the FLAME files are licensed, mkdata ships none)"
            )


@dataclass(frozen=True, eq=False)
class FaceSetup:
    """What every portrait of a run or a build shares (see the module docstring).

    Attributes:
        config: the resolved pipeline preset.
        layout: the UV layout every texture is in (``mp468-v1``, an OBJ's, or ``flame2020``).
        geometry: the geometry backend's spec.
        prior: the coarse step's albedo prior (D, B_d, S, B_s); None: the built-in regional prior
            (:func:`mkdata.priors.builtin_prior`), made for each raster.
        key: a digest of all of the above, so that a worker can keep what it made from a setup.
    """

    config: PipelineConfig
    layout: UVLayout
    geometry: GeometrySpec
    prior: AlbedoPrior | None
    key: str

    @property
    def uv_layout(self) -> str:
        return self.layout.name

    def detector(self):
        """A new geometry backend for this setup (the caller closes it)."""
        detect = self.config.detect
        options = dict(
            min_face_px=detect.min_face_px,
            max_faces=detect.max_faces,
            max_outside=detect.max_outside,
        )
        if self.geometry.face_model == "flame":
            from mkdata.geometry.flame.backend import FlameBackend

            return FlameBackend(self.geometry.flame_dir, **options)
        from mkdata.geometry.mediapipe_backend import MediaPipeFaceMesh

        return MediaPipeFaceMesh(
            canonical_vertices=self.layout.vertices, triangles=self.layout.triangles, **options
        )


def _key(config: PipelineConfig, layout: UVLayout, geometry: GeometrySpec) -> str:
    payload = json.dumps(
        {
            "config": config.config_hash,
            "layout": layout.name,
            "vertices": layout.n_vertices,
            "geometry": [geometry.face_model, geometry.flame_dir],
        },
        sort_keys=True,
    )
    return hashlib.sha256(payload.encode()).hexdigest()[:16]


def resolve_face_setup(
    pipeline: str | Path | PipelineConfig = "eg2023",
    *,
    uv_size: int | None = None,
    uv_layout: str | Path | UVLayout | None = None,
    face_model: str = "mediapipe",
    flame_dir: str | Path | None = None,
) -> FaceSetup:
    """Resolve a preset (name, TOML file or config), a UV layout and a face model into a
    :class:`FaceSetup`.

    ``face_model="flame"`` loads the FLAME files of ``flame_dir`` (an error names a missing or
    malformed one before any portrait is read), uses FLAME's UV layout and AlbedoMM's albedo
    prior (when the folder has it), and registers the ``flame2020`` layout for this process so
    that later reads of its results find it.

    Raises:
        ConfigError: an unknown preset, face model or a FLAME folder that does not load.
        LayoutError: an unknown layout name or a malformed layout OBJ.
    """
    config = pipeline if isinstance(pipeline, PipelineConfig) else load_pipeline(pipeline)
    config = config.with_overrides(uv_size=uv_size)
    GeometrySpec(face_model, None if flame_dir is None else str(flame_dir))  # the options agree
    if flame_dir is not None:
        flame_dir = Path(flame_dir)
        if not flame_dir.is_dir():
            raise ConfigError("--flame-dir is not a folder", flame_dir)
        flame_dir = str(flame_dir.resolve())
    geometry = GeometrySpec(face_model, flame_dir)
    prior = None
    if face_model == "flame":
        if uv_layout is not None:
            raise ConfigError(
                "--uv-layout does not go with --face-model flame (FLAME brings its own UV layout)"
            )
        from mkdata.geometry.flame.backend import flame_albedo_prior, register_flame_layout
        from mkdata.uv.layout import rasterize_layout

        layout = register_flame_layout(flame_dir)
        prior = flame_albedo_prior(rasterize_layout(layout, config.uv_size), flame_dir)
    elif isinstance(uv_layout, UVLayout):
        layout = uv_layout
    else:
        layout = load_layout(uv_layout)
    return FaceSetup(config, layout, geometry, prior, _key(config, layout, geometry))
