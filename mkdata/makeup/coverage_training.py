"""Training the learned makeup coverage (:mod:`mkdata.makeup.coverage`): the network on pairs of
bare and painted refined albedos, and what a checkpoint carries besides it, the natural colours
and the bare-skin subspace of its own bare training faces."""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
import torch
import torch.nn.functional as F

from mkdata.errors import ConfigError
from mkdata.makeup.bare_subspace import BareSubspace
from mkdata.makeup.coverage import (
    CHECKPOINT_FORMAT,
    PRODUCTS,
    REMOVAL_EPS,
    SUBSPACE_COMPONENTS,
    SUBSPACE_REGIONS,
    CoverageNet,
    CoverageSettings,
    _area,
    _Prepared,
    allowed_regions,
    coverage_inputs,
    layout_channels,
)
from mkdata.makeup.natural_colours import NaturalColours
from mkdata.makeup.prior_extractor import PriorExtractor
from mkdata.render.filters import gaussian_blur2d
from mkdata.uv.layout import UVRaster


@dataclass(frozen=True)
class CoverageExample:
    """One training albedo of a face, in the UV space of ``raster`` (size N).

    Attributes:
        albedo: (3, N, N) refined albedo D of ``mkdata run``.
        visibility: (N, N) the run's visibility.
        coverage: (3, N, N) painted opacity per product (:data:`PRODUCTS`) mapped into UV; zeros
            for a bare face.
        face: name of the face (the bare portrait); examples of one face share it.
        painted: False for the bare face itself.
        photo_bare: for a painted face, (3, N, N) B*, the albedo that under this run's own
            shading and specular reproduces the unpainted photo over the texels it shows
            (:func:`~mkdata.evaluation.painted_looks.photo_bare_albedo`); the removal head's
            target with ``removal_target = "photo"``. None: the face's bare run is the target.
    """

    albedo: torch.Tensor
    visibility: torch.Tensor
    coverage: torch.Tensor
    face: str
    painted: bool
    photo_bare: torch.Tensor | None = None


def _state(
    net: CoverageNet,
    settings: CoverageSettings,
    layout: str,
    about: dict,
    natural: NaturalColours | None,
    subspace: BareSubspace | None = None,
) -> dict:
    return {
        "format": CHECKPOINT_FORMAT,
        "settings": asdict(settings),
        "uv_layout": layout,
        "net": net.state_dict(),
        "about": about,
        "natural": asdict(natural) if natural else None,
        "bare_subspace": subspace.to_dict() if subspace is not None else None,
    }


#: fewest bare faces whose natural colours a checkpoint measures (else it keeps the shipped ones)
MIN_NATURAL_FACES = 5


def _natural_colours_of(bare: list[CoverageExample], raster: UVRaster) -> NaturalColours | None:
    """The prior extractor's natural colours measured on the bare training faces."""
    if len({e.face for e in bare}) < MIN_NATURAL_FACES:
        return None
    from mkdata.makeup.training import measure_natural_colours

    return measure_natural_colours(
        [(e.albedo, raster, e.visibility) for e in bare],
        source=f"the {len(bare)} bare faces a coverage checkpoint was trained on",
    )


def _bare_subspace_of(bare: list[CoverageExample], raster: UVRaster) -> BareSubspace | None:
    """The PCA of the bare training faces' albedos (one per face), or None with fewer than
    :data:`MIN_NATURAL_FACES` faces."""
    first = {}
    for e in bare:
        first.setdefault(e.face, e)
    if len(first) < MIN_NATURAL_FACES:
        return None
    albedos = np.stack([e.albedo.cpu().numpy() for e in first.values()])
    return BareSubspace.from_albedos(
        albedos,
        raster.covered.cpu().numpy(),
        SUBSPACE_COMPONENTS,
        name=f"the {len(first)} bare faces of a coverage checkpoint",
        uv_layout=raster.layout.name,
    )


#: softening (texels at the network's size) of the regions' edges where mix_bare moves another
#: face's natural colours onto a bare face
MIX_EDGE_SIGMA = 1.5


def natural_mix(
    albedo: torch.Tensor,
    field: torch.Tensor,
    donor_albedo: torch.Tensor,
    donor_field: torch.Tensor,
    where: torch.Tensor,
) -> torch.Tensor:
    """A bare face wearing another bare face's natural colours (``mix_bare``).

    D' = D exp(w (log(D_k / F_k) - log(D / F))): over ``where`` = w in [0, 1] the albedo D
    relative to its skin field F becomes the donor's D_k relative to its F_k, texel by texel, so
    the face keeps its own skin tone and takes the donor's lips, sockets or cheeks.

    Args:
        albedo, field, donor_albedo, donor_field: (3, S, S) linear albedos and skin fields in one
            UV space; where: (S, S).
    Returns: (3, S, S) in [0, 1].
    """

    def log_ratio(d, f):
        return torch.log(d.clamp(min=1e-3)) - torch.log(f.clamp(min=1e-3))

    shift = log_ratio(donor_albedo, donor_field) - log_ratio(albedo, field)
    return (albedo * torch.exp(where.to(albedo.device) * shift)).clamp(0, 1)


def train_coverage(
    examples: list[CoverageExample],
    raster: UVRaster,
    settings: CoverageSettings = CoverageSettings(),
    *,
    device: str = "cpu",
    about: dict | None = None,
    progress=None,
) -> dict:
    """Train :class:`CoverageNet` on ``examples`` (all in the UV space of ``raster``): its
    coverage (L1 against the painted opacity over the face) and its removal head (L1 against the
    log change to each painted face's bare skin, as ``settings.removal_target`` says, over the
    products' grown regions, weighted by ``settings.removal_weight``; ``final_loss`` is their
    sum). Returns the checkpoint state
    (:func:`save_coverage` writes it). ``about`` is stored as it is (what the
    examples were made from), with the training's ``threads``: it computes with torch's thread
    count as it is when called, and the same examples, settings and threads give the same
    network bit for bit (at another count, another network: docs/extraction.md);
    ``progress(step, steps, loss)`` is called every step."""
    faces = {e.face for e in examples}
    bare = [e for e in examples if not e.painted]
    if not bare or len(bare) == len(examples):
        raise ConfigError(
            "training the coverage needs bare faces and painted ones "
            f"({len(bare)} bare of {len(examples)} examples)"
        )
    natural = _natural_colours_of(bare, raster)
    subspace = _bare_subspace_of(bare, raster)
    torch.manual_seed(settings.seed)
    rng = np.random.default_rng(settings.seed)
    size = settings.uv_size
    prior = PriorExtractor()
    face = _area(raster.covered.float()[None], size)[0].to(device)
    static = layout_channels(raster, size).to(device)
    allowed = allowed_regions(raster, size).to(device)
    prepared = [
        _Prepared(prior, e.albedo, raster, e.visibility, size) for e in examples
    ]  # each albedo's skin field once
    targets = [_area(e.coverage, size).to(device) for e in examples]
    bare_of = {e.face: i for i, e in enumerate(examples) if not e.painted}
    painted = [i for i, e in enumerate(examples) if e.painted and e.face in bare_of]
    bare_idx = [bare_of[f] for f in sorted(bare_of)]

    def inputs(d, f, v):
        return coverage_inputs(d.to(device), f.to(device), v.to(device), face)

    def removal(made_up, bare):
        """The removal head's target: log(B + eps) - log(D + eps)."""
        bare, made_up = bare.to(device), made_up.to(device)
        return torch.log(bare + REMOVAL_EPS) - torch.log(made_up + REMOVAL_EPS)

    def log_ratio(a, b):
        return (torch.log(a.clamp(min=1e-3)) - torch.log(b.clamp(min=1e-3))).to(device)

    no_change = torch.zeros(3, size, size, device=device)
    # per painted face i, once (the moved examples' targets differ per draw):
    # - removals: the head's target, the log change to i's bare albedo, which is its own bare
    #   run's, or with removal_target "photo" B* over the texels the photo shows (weighted by the
    #   visibility) and the bare run's over the rest (the completion's);
    # - moved_changes: what a moved example takes from i, the change the decomposition made to
    #   its albedo; bare_shifts: with removal_target "photo", the ratio of its B* to its bare run
    removals, moved_changes, bare_shifts = {}, {}, {}
    for i in painted:
        run = prepared[bare_of[examples[i].face]].albedo
        bare_albedo = run
        photo_bare = examples[i].photo_bare
        if settings.removal_target == "photo" and photo_bare is not None:
            seen = prepared[i].visibility.clamp(0, 1)[None]
            bare_albedo = seen * _area(photo_bare, size) + (1 - seen) * run
            bare_shifts[i] = log_ratio(bare_albedo, run)
        removals[i] = removal(prepared[i].albedo, bare_albedo)
        moved_changes[i] = log_ratio(prepared[i].albedo, run)

    # mix_bare: the products' regions, softened at their edges, where another bare face's
    # natural colours are moved onto a bare face
    mixing = (
        gaussian_blur2d(allowed[None], MIX_EDGE_SIGMA)[0].clamp(0, 1)
        if settings.mix_bare > 0 and len(bare_idx) > 1
        else None
    )

    def draw():
        kind = rng.random()
        if kind < settings.bare_share or not painted:
            i = bare_idx[rng.integers(len(bare_idx))]
            p = prepared[i]
            albedo = p.albedo
            if mixing is not None and rng.random() < settings.mix_bare:
                k = bare_idx[rng.integers(len(bare_idx) - 1)]
                k = k if k != i else bare_idx[-1]
                chosen = rng.random(len(PRODUCTS)) < 0.5
                if not chosen.any():
                    chosen[rng.integers(len(PRODUCTS))] = True
                where = mixing[torch.as_tensor(chosen, device=device)].amax(0)
                albedo = natural_mix(
                    p.albedo, p.field, prepared[k].albedo, prepared[k].field, where
                )
            return inputs(albedo, p.field, p.visibility), targets[i], no_change
        i = painted[rng.integers(len(painted))]
        if kind < settings.bare_share + settings.painted_share:
            p = prepared[i]
            return inputs(p.albedo, p.field, p.visibility), targets[i], removals[i]
        # the decomposed paint of face i, for some of its products, on the bare face j
        j = bare_idx[rng.integers(len(bare_idx))]
        keep = torch.as_tensor(rng.random(len(PRODUCTS)) < settings.keep_product, device=device)
        target = targets[i] * keep[:, None, None]
        reach = F.max_pool2d((target.amax(0) > 0.01).float()[None, None], 5, 1, 2)[0, 0]
        onto = prepared[j]
        # face i's change moved onto face j; the bare skin to reach there is face j's, times face
        # i's ratio of its B* to its bare run (none with removal_target "bare_run")
        moved = (onto.albedo.to(device) * torch.exp(moved_changes[i] * reach)).clamp(0, 1)
        goal = onto.albedo.to(device)
        if i in bare_shifts:
            goal = (goal * torch.exp(bare_shifts[i] * reach)).clamp(0, 1)
        return inputs(moved, onto.field, onto.visibility), target, removal(moved, goal)

    net = CoverageNet(4 + static.shape[0], settings.width).to(device)
    products = allowed.amax(0) * face  # where the removal head is trained
    opt = torch.optim.Adam(net.parameters(), settings.lr)
    history = []
    # torch's threads stay as they are for the whole training (no rebalance): a float summed in
    # another order sends the optimisation elsewhere, and a checkpoint must not depend on what
    # else was computing on the machine meanwhile
    threads = torch.get_num_threads()
    for step in range(settings.steps):
        batch = [draw() for _ in range(settings.batch_size)]
        x = torch.stack([b[0] for b in batch])
        y = torch.stack([b[1] for b in batch])
        r = torch.stack([b[2] for b in batch])
        if settings.flip > 0:
            mirrored = torch.as_tensor(rng.random(len(batch)) < settings.flip, device=device)
            x = torch.where(mirrored[:, None, None, None], x.flip(-1), x)
            y = torch.where(mirrored[:, None, None, None], y.flip(-1), y)
            r = torch.where(mirrored[:, None, None, None], r.flip(-1), r)
        x = torch.cat([x, static.expand(len(x), -1, -1, -1)], 1)
        coverage, change = net.predict(x)
        loss = 10 * ((coverage * allowed - y).abs() * face).mean()
        loss = loss + settings.removal_weight * 10 * ((change - r).abs() * products).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        history.append(float(loss.detach()))
        if progress is not None:
            progress(step + 1, settings.steps, history[-1])
    info = dict(about or {})
    info.update(
        faces=len(faces),
        examples=len(examples),
        painted=len(painted),
        final_loss=float(np.median(history[-50:])),
        threads=threads,
        natural_colours=(
            f"measured on its {natural.faces} bare faces"
            if natural
            else f"the shipped ones (fewer than {MIN_NATURAL_FACES} bare faces)"
        ),
        bare_subspace=(
            f"{len(subspace.basis)} components of its bare faces, used over the "
            + ", ".join(SUBSPACE_REGIONS)
            if subspace is not None
            else f"none (fewer than {MIN_NATURAL_FACES} bare faces)"
        ),
    )
    return _state(net.cpu(), settings, raster.layout.name, info, natural, subspace)


__all__ = ["MIN_NATURAL_FACES", "CoverageExample", "natural_mix", "train_coverage"]
