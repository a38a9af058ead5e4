"""The settings of every step, one frozen dataclass per table of a pipeline preset
(``pipelines/*.toml``): ``[detect]``, ``[unwrap]``, ``[mask]``, ``[coarse]`` and ``[refine]``.

They sit beneath both the preset loader (:mod:`mkdata.config`) and the steps that use them, so
neither imports the other for them.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class DetectSettings:
    """Face detection settings (``[detect]``)."""

    min_face_px: int = 64
    max_faces: int = 5
    max_outside: float = 0.15


@dataclass(frozen=True)
class UnwrapSettings:
    """Settings of :func:`unwrap` (the ``[unwrap]`` table of a pipeline preset).

    Attributes:
        cos_min: cosine between normal and view direction below which visibility is 0.
        cos_full: cosine above which foreshortening no longer lowers visibility.
        depth_tolerance: self-occlusion tolerance as a fraction of the face width.
        mask_erode_px: erosion (pixels per 256 px of face width) of the image mask, so that
            texels at a mask boundary do not mix skin and occluder colours.
    """

    cos_min: float = 0.15
    cos_full: float = 0.65
    depth_tolerance: float = 0.02
    mask_erode_px: float = 1.0


@dataclass(frozen=True)
class MeshMaskSettings:
    """Colour-outlier rejection for masks derived from the mesh.

    Attributes:
        threshold: robust z-score (median / MAD) above which a skin pixel is an outlier.
        dark_ratio: pixels darker than this fraction of the median skin luminance are outliers
            (hair fringes, dark frames).
        min_blob_px: outlier speckles smaller than this radius (pixels per 256 px of face width)
            are removed by an opening.
        texture_threshold: skin pixels whose fine detail exceeds the face's median detail by
            this log ratio, in regions reaching the face's border, are outliers (hair that passes
            the colour test; :func:`mkdata.masks.texture_outliers`). 0 turns the test off.
    """

    threshold: float = 4.0
    dark_ratio: float = 0.3
    min_blob_px: float = 1.0
    texture_threshold: float = 0.0


@dataclass(frozen=True)
class CoarseSettings:
    """Settings of the coarse fit (``[coarse]`` of a preset); weights are the paper's."""

    fit_size: int = 128
    iterations: int = 300
    lr: float = 0.03
    w_photo: float = 19.2
    w_skin: float = 3.0
    w_reg: float = 3e-4
    w_gamma: float = 1.7e-2
    w_delta: float = 1.0
    w_light: float = 1.0
    shininess_init: float = 200.0
    min_shininess: float = 32.0
    max_direction_offset: float = 0.2
    #: SH lighting of one colour (:func:`mkdata.shading.sh.one_light_colour`): the shading may
    #: not change colour across the face, so colour the photo shows stays in the albedo
    one_light_colour: bool = False


@dataclass(frozen=True)
class RefineSettings:
    """Settings of the refinement (``[refine]`` of a preset); weights are the paper's.

    Attributes:
        stages: ((size, iterations), ...) run in order; the last size is the output size.
        lr, lr_decay: Adam learning rate, multiplied by ``lr_decay`` over each stage
            (``decay_per_stage``) or over the whole schedule.
        stage_lr: optional starting learning rate of each stage (with ``decay_per_stage``); a
            later stage starts near the optimum and a full-size first Adam step would perturb it.
        reinit_albedo: at a stage change, take the albedo's high band from (T_f - R^s) / D^S
            instead of carrying it up (measured worse; kept for experiments).
        init: "shading" (D_f starts at (T_f - R_c^s) / D_c^S, which reproduces T_f) or "coarse"
            (D_f starts at D_c, as the paper's Fig. 3 describes).
        blur_kernel, blur_sigma: the prior's Gaussian K at the output size (scaled at lower stages).
        masked_pyramid: coarser stages average only face texels and weight each texel by the
            face area it covers, and a stage change carries face texels up from face texels only.
            Without it the texels along the mask's edge start every stage from a mix with the
            background: on XMY-074 of mt-sample, half of the gap to the single-resolution
            schedule's albedo prior sat in the 4-texel band along the edge (6% of the face texels
            at 512; measured by a study since removed, CHANGELOG).
        scale_tv: scale TV by size / output size at coarser stages (TV of a smooth map grows as
            1 / texel size). scale_tv_normal: the same for the normal's TV only; without it the
            coarse stages flatten N_f away from N_c.
    """

    stages: tuple = ((512, 500),)
    lr: float = 1e-2
    lr_decay: float = 0.1
    w_recons: float = 40.0
    w_perceptual: float = 5.0
    w_tv: float = 10.0
    w_prior: float = 1.0
    w_albedo: float = 4.0
    w_normal: float = 1.0
    w_specular: float = 1.0
    w_sh: float = 1.0
    blur_kernel: int = 11
    blur_sigma: float = 2.0
    init: str = "shading"
    decay_per_stage: bool = True
    reinit_albedo: bool = False
    masked_pyramid: bool = False
    stage_lr: tuple = ()
    scale_tv: bool = False
    scale_tv_normal: bool = False
    #: L_f^sh of one colour, as the coarse fit's ``one_light_colour``
    one_light_colour: bool = False

    @property
    def iterations(self) -> int:
        return int(sum(it for _, it in self.stages))

    @property
    def size(self) -> int:
        return int(self.stages[-1][0])
