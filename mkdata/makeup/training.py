"""Training of the learned extractor E (paper Sec. 3.3) and its use as an extractor.

Losses (paper weights): cycle L1 20, perceptual 2, adversarial 5 (LSGAN, two PatchGAN
discriminators: one tells made-up albedos, one bare skin), TV 8 on the extracted bare skin and
makeup, and BeautyGAN's histogram-matching makeup loss 1 over the brow, eye and lip regions
(D_n^m against D_m, D_m^b against D_n). Added, as issue C asks: a supervised term on synthetic
pairs (the generator of :mod:`mkdata.makeup.synthetic` gives the truth) and an identity term (a
bare albedo must come out with A = 1).

The transfer of the paper: D_n^m = A (.) D_n + (1 - A) (.) D_m^m puts the extracted makeup on a
bare face.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from mkdata.errors import ConfigError, check_number
from mkdata.io.checkpoints import read_checkpoint, save_checkpoint
from mkdata.losses import structural_loss, total_variation
from mkdata.makeup.blend import exact_blend
from mkdata.makeup.natural_colours import NaturalColours, region_log_ratio
from mkdata.makeup.networks import ExtractorNet, PatchDiscriminator
from mkdata.makeup.prior_extractor import PriorExtractor, seen_part
from mkdata.makeup.synthetic import MadeUp, MakeupSpec, apply_makeup, sample_spec
from mkdata.render.filters import gaussian_blur2d
from mkdata.runtime import rebalance
from mkdata.synthetic import skin_albedo
from mkdata.uv.layout import UVRaster

CHECKPOINT_FORMAT = "mkdata-extractor-v1"


@dataclass(frozen=True)
class TrainSettings:
    """Settings of :func:`train_extractor` (stored in every checkpoint)."""

    uv_size: int = 128
    steps: int = 200
    batch_size: int = 2
    lr: float = 1e-4
    synthetic_ratio: float = 0.5
    seed: int = 0
    checkpoint_every: int = 50
    width: int = 32
    blocks: int = 4
    w_cycle: float = 20.0
    w_perceptual: float = 2.0
    w_adversarial: float = 5.0
    w_tv: float = 8.0
    w_makeup: float = 1.0
    w_supervised: float = 20.0
    w_identity: float = 10.0
    augment_bare: bool = False
    tone_jitter: float = 0.05

    def __post_init__(self) -> None:
        check_number("--uv-size", self.uv_size, at_least=16, at_most=8192)
        check_number("--steps", self.steps, at_least=1)
        check_number("--batch-size", self.batch_size, at_least=1)
        check_number("--synthetic-ratio", self.synthetic_ratio, at_least=0, at_most=1)
        check_number("--checkpoint-every", self.checkpoint_every, at_least=1)
        check_number("lr", self.lr, above=0)
        check_number("tone_jitter", self.tone_jitter, at_least=0)


@dataclass
class AlbedoSet:
    """Training albedos (3, N, N): ``makeup`` ones and ``bare`` (non-makeup) ones."""

    makeup: list
    bare: list


def histogram_loss(
    output: torch.Tensor, reference: torch.Tensor, mask: torch.Tensor
) -> torch.Tensor:
    """BeautyGAN's makeup loss for one region: L1 between ``output`` and its histogram-matched
    version (each channel's values replaced by the reference's values of the same rank).

    output, reference: (B, 3, N, N); mask: (N, N) bool region.
    """
    x = output[:, :, mask]  # (B, 3, K)
    y = reference[:, :, mask].detach()
    y_sorted = torch.sort(y, dim=-1).values
    rank = torch.argsort(torch.argsort(x, dim=-1), dim=-1)
    target = torch.gather(y_sorted, -1, rank)
    return (x - target).abs().mean()


def lsgan(scores: torch.Tensor, real: bool) -> torch.Tensor:
    return (scores - (1.0 if real else 0.0)).pow(2).mean()


def _checkpoint_state(
    settings, generator, disc_m, disc_b, opt_g, opt_d, step, layout_name, rng
) -> dict:
    return {
        "format": CHECKPOINT_FORMAT,
        "settings": asdict(settings),
        "uv_layout": layout_name,
        "step": step,
        "generator": generator.state_dict(),
        "disc_makeup": disc_m.state_dict(),
        "disc_bare": disc_b.state_dict(),
        "opt_g": opt_g.state_dict(),
        "opt_d": opt_d.state_dict(),
        "torch_rng": torch.get_rng_state(),
        "numpy_rng": rng.bit_generator.state,
    }


def _load_checkpoint(path: Path, device: str) -> dict:
    state = read_checkpoint(path, device, what="extractor checkpoint")
    if state.get("format") != CHECKPOINT_FORMAT:
        raise ConfigError("not an mkdata extractor checkpoint", path)
    return state


def _batch(items: list, rng: np.random.Generator, size: int, make) -> torch.Tensor:
    if items:
        return torch.stack([items[int(i)] for i in rng.integers(0, len(items), size)])
    return torch.stack([make() for _ in range(size)])


def augment_bare(
    albedos: torch.Tensor, raster: UVRaster, rng: np.random.Generator, tone_jitter: float
) -> torch.Tensor:
    """Other bare faces from (B, 3, N, N) bare albedos: each mirrored across the layout's symmetry
    with probability 1/2, and its skin tone changed by a gain per channel, exp(N(0, tone_jitter)).
    A bare face mirrored or in another tone is still bare, so the identity term sees more bare
    faces than the dataset has. Off by default: on the held-out protocol of
    benchmarks/train_eval_extractor.py it did not remove E's false makeup on unseen bare faces
    (README, "Makeup")."""
    out = []
    for albedo in albedos:
        if rng.random() < 0.5:
            mirrored, valid = raster.mirror(albedo)
            albedo = torch.where(valid.to(albedo.device), mirrored, albedo)
        gain = torch.from_numpy(np.exp(rng.normal(0.0, tone_jitter, 3)).astype(np.float32)).to(
            albedo
        )
        out.append((albedo * gain[:, None, None]).clamp(0, 1))
    return torch.stack(out)


def train_extractor(
    data: AlbedoSet,
    raster: UVRaster,
    settings: TrainSettings,
    checkpoint: str | Path,
    *,
    device: str = "cpu",
    resume: bool = True,
    progress=None,
) -> dict:
    """Train E; saves ``checkpoint`` every ``checkpoint_every`` steps and at the end.

    With ``resume`` and an existing checkpoint, training continues from its step with its RNG
    states (the settings must match). ``progress(step, steps, losses)`` is called after every
    step, and once with the checkpoint's step (and no losses) when a training resumes. Returns
    the last losses.
    """
    checkpoint = Path(checkpoint)
    torch.manual_seed(settings.seed)
    rng = np.random.default_rng(settings.seed)
    generator = ExtractorNet(settings.width, settings.blocks).to(device)
    disc_m, disc_b = PatchDiscriminator().to(device), PatchDiscriminator().to(device)
    opt_g = torch.optim.Adam(generator.parameters(), lr=settings.lr, betas=(0.5, 0.999))
    opt_d = torch.optim.Adam(
        list(disc_m.parameters()) + list(disc_b.parameters()), lr=settings.lr, betas=(0.5, 0.999)
    )
    step = 0
    if resume and checkpoint.is_file():
        state = _load_checkpoint(checkpoint, device)
        if state.get("format") != CHECKPOINT_FORMAT:
            raise ConfigError("not an mkdata extractor checkpoint", checkpoint)
        saved = {k: v for k, v in state["settings"].items() if k != "steps"}
        if saved != {k: v for k, v in asdict(settings).items() if k != "steps"}:
            raise ConfigError(
                "checkpoint was trained with other settings; use a new -o or --no-resume",
                checkpoint,
            )
        generator.load_state_dict(state["generator"])
        disc_m.load_state_dict(state["disc_makeup"])
        disc_b.load_state_dict(state["disc_bare"])
        opt_g.load_state_dict(state["opt_g"])
        opt_d.load_state_dict(state["opt_d"])
        torch.set_rng_state(state["torch_rng"])
        rng.bit_generator.state = state["numpy_rng"]
        step = int(state["step"])
    face = raster.covered.to(device)
    weight = face.float()[None, None]
    regions = [raster.masks[r].to(device) for r in ("brows", "eye_surrounds", "lips")]
    n = settings.batch_size

    def procedural() -> torch.Tensor:
        return skin_albedo(raster, rng).to(device)

    last: dict = {"step": step}  # what a resumed, finished training returns
    if progress is not None and step:
        progress(step, settings.steps, last)  # a resumed training starts where it stopped

    def bare_batch() -> torch.Tensor:
        batch = _batch(data.bare, rng, n, procedural).to(device)
        return (
            augment_bare(batch, raster, rng, settings.tone_jitter)
            if settings.augment_bare and data.bare
            else batch
        )

    while step < settings.steps:
        rebalance()
        bare_n = bare_batch()
        synthetic = rng.random() < settings.synthetic_ratio or not data.makeup
        if synthetic:
            bases = bare_batch()
            made = [apply_makeup(b, sample_spec(rng), raster) for b in bases]
            d_m = torch.stack([m.albedo for m in made])
        else:
            d_m = _batch(data.makeup, rng, n, procedural).to(device)
        b_m, m_m, a_m = generator(d_m)
        b_n, m_n, a_n = generator(bare_n)
        rec_m = a_m * b_m + (1 - a_m) * m_m
        rec_n = a_n * b_n + (1 - a_n) * m_n
        transfer = a_m * bare_n + (1 - a_m) * m_m
        w = weight.expand(n, 1, -1, -1)
        cycle = ((rec_m - d_m).abs() * w).mean() + ((rec_n - bare_n).abs() * w).mean()
        perceptual = structural_loss(rec_m, d_m, w) + structural_loss(rec_n, bare_n, w)
        adversarial = lsgan(disc_m(transfer * w), True) + lsgan(disc_b(b_m * w), True)
        tv = total_variation(b_m, w) + total_variation(m_m * (1 - a_m), w)
        makeup = sum(
            histogram_loss(transfer, d_m, r) + histogram_loss(b_m, bare_n, r) for r in regions
        )
        identity = ((1 - a_n) * w).mean()
        supervised = torch.zeros((), device=device)
        if synthetic:
            truth_b = torch.stack([m.bare for m in made])
            truth_a = torch.stack([m.alpha for m in made])
            truth_blend = torch.stack([m.makeup_blend for m in made])
            supervised = (
                ((b_m - truth_b).abs() + ((1 - a_m) * m_m - truth_blend).abs()) * w
            ).mean() + ((a_m - truth_a).abs() * w).mean()
        s = settings
        loss_g = (
            s.w_cycle * cycle
            + s.w_perceptual * perceptual
            + s.w_adversarial * adversarial
            + s.w_tv * tv
            + s.w_makeup * makeup
            + s.w_supervised * supervised
            + s.w_identity * identity
        )
        opt_g.zero_grad(set_to_none=True)
        loss_g.backward()
        opt_g.step()
        loss_d = (
            lsgan(disc_m(d_m * w), True)
            + lsgan(disc_m(transfer.detach() * w), False)
            + lsgan(disc_b(bare_n * w), True)
            + lsgan(disc_b(b_m.detach() * w), False)
        )
        opt_d.zero_grad(set_to_none=True)
        loss_d.backward()
        opt_d.step()
        step += 1
        last = {
            "step": step,
            "generator": float(loss_g.detach()),
            "discriminators": float(loss_d.detach()),
            "cycle": float(cycle.detach()),
            "supervised": float(supervised.detach()),
            "identity": float(identity.detach()),
        }
        if progress is not None:
            progress(step, settings.steps, last)
        if step % settings.checkpoint_every == 0 or step == settings.steps:
            save_checkpoint(
                checkpoint,
                _checkpoint_state(
                    settings, generator, disc_m, disc_b, opt_g, opt_d, step, raster.layout.name, rng
                ),
            )
    return last


class LearnedExtractor:
    """A trained E loaded from a checkpoint; ``extract(albedo, raster)`` -> :class:`MadeUp`."""

    def __init__(self, path: str | Path, device: str = "cpu", state: dict | None = None) -> None:
        path = Path(path)
        if state is None:
            state = _load_checkpoint(path, device)
        elif state.get("format") != CHECKPOINT_FORMAT:  # read already (load_extractor)
            raise ConfigError("not an mkdata extractor checkpoint", path)
        self.settings = TrainSettings(**state["settings"])
        self.uv_layout = state["uv_layout"]
        self.name = str(path)
        self.net = ExtractorNet(self.settings.width, self.settings.blocks).to(device)
        self.net.load_state_dict(state["generator"])
        self.net.eval()
        self.device = device

    @torch.no_grad()
    def extract(
        self, albedo: torch.Tensor, raster: UVRaster, visibility: torch.Tensor | None = None
    ) -> MadeUp:
        if raster.layout.name != self.uv_layout:
            raise ConfigError(
                f"extractor was trained in UV layout {self.uv_layout!r}, the albedo is in "
                f"{raster.layout.name!r}"
            )
        size = albedo.shape[-1]
        x = albedo[None].to(self.device)
        if size != self.settings.uv_size:
            x = F.interpolate(x, size=(self.settings.uv_size,) * 2, mode="area")
        bare, makeup, alpha = self.net(x.clamp(0, 1))
        if size != self.settings.uv_size:
            up = lambda t: F.interpolate(t, size=(size, size), mode="bilinear", align_corners=False)  # noqa: E731
            bare, makeup, alpha = up(bare), up(makeup), up(alpha)
        face = raster.covered.to(self.device).float()
        alpha = (alpha[0] * face + (1 - face)).clamp(0, 1)
        makeup = makeup[0] * face
        albedo_d = albedo.to(self.device)
        bare, makeup = exact_blend(albedo_d, alpha, makeup, bare[0], face)
        return MadeUp(
            albedo=albedo,
            bare=bare.cpu(),
            makeup=makeup.cpu(),
            alpha=alpha.cpu(),
            spec=MakeupSpec(),
            layers={},
        )


def measure_natural_colours(albedos, *, source: str = "", progress=None) -> NaturalColours:
    """Measure the statistics on bare faces.

    Args:
        albedos: iterable of ``(albedo (3, N, N), raster)`` or ``(albedo, raster, visibility
            (N, N))`` of bare (non-makeup) faces; with the visibility, the lips and cheeks are
            measured where the photo showed them, as the extractor judges them.
        source: what the faces are, recorded in the result.
    """
    lips_texel, lip_means, cheeks, eyes, eyes_within, eye_logs = [], [], [], [], [], []
    raw = PriorExtractor(natural=None)
    for i, item in enumerate(albedos):
        albedo, raster = item[0], item[1]
        visibility = item[2] if len(item) > 2 else None
        masks = raster.masks
        skin_field = raw.skin_field(albedo, raster)
        smooth = gaussian_blur2d(albedo[None], max(raster.size / 256, 0.5))[0]
        lips = seen_part(masks["lips"], visibility)
        lips_texel.append(
            (
                torch.log(albedo[:, lips].clamp(min=1e-3))
                - torch.log(skin_field[:, lips].clamp(min=1e-3))
            )
            .median(1)
            .values
        )
        lip_means.append(region_log_ratio(albedo, skin_field, lips))
        for side in ("left_cheek", "right_cheek"):
            cheeks.append(region_log_ratio(albedo, skin_field, seen_part(masks[side], visibility)))
        eye = torch.log(smooth[:, masks["eye_surrounds"]].clamp(min=1e-3)) - torch.log(
            skin_field[:, masks["eye_surrounds"]].clamp(min=1e-3)
        )
        chroma = eye - eye.mean(0, keepdim=True)
        median = chroma.median(1).values
        eyes.append(median)
        eye_logs.append(eye.median(1).values)
        eyes_within.append((chroma - median[:, None]).abs().median(1).values * 1.4826)
        if progress is not None:
            progress(i + 1)
    if len(lip_means) < 5:
        raise ConfigError(
            f"measuring natural colours needs at least 5 bare faces, got {len(lip_means)}"
        )
    lips_texel, lip_means, cheeks = (
        torch.stack(v).double().numpy() for v in (lips_texel, lip_means, cheeks)
    )
    eyes, eyes_within = (
        torch.stack(eyes).double().numpy(),
        torch.stack(eyes_within).double().numpy(),
    )
    lip_log_mean = lips_texel.mean(0)
    # the lip test runs on log(D / B_p), B_p = field x the natural lip ratio: the same
    # differences, shifted by the ratio
    lip_test = lip_means - lip_log_mean
    cheek_log_mean = cheeks.mean(0)

    def vec(a):
        return tuple(round(float(x), 5) for x in a)

    def cov(a):
        return tuple(vec(r) for r in np.cov(a.T))

    return NaturalColours(
        lip_log_mean=vec(lip_log_mean),
        lip_log_sd=vec(lips_texel.std(0)),
        lip_test_mean=vec(lip_test.mean(0)),
        lip_test_cov=cov(lip_test),
        cheek_log_mean=vec(cheek_log_mean),
        cheek_test_mean=(0.0, 0.0, 0.0),
        cheek_test_cov=cov(cheeks - cheek_log_mean),
        eye_log_mean=vec(torch.stack(eye_logs).double().numpy().mean(0)),
        eye_chroma_mean=vec(eyes.mean(0)),
        eye_chroma_sd=vec(np.sqrt(eyes.std(0) ** 2 + eyes_within.mean(0) ** 2)),
        faces=len(lip_means),
        source=source,
    )
