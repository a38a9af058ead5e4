"""The learned coverage (mkdata.makeup.coverage) and mkdata train coverage."""

from __future__ import annotations

import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch
import torch.nn.functional as F
from PIL import Image
from typer.testing import CliRunner

from mkdata.cli import app
from mkdata.errors import ConfigError, MkdataError
from mkdata.io.checkpoints import save_checkpoint
from mkdata.makeup.coverage import (
    PRODUCTS,
    CoverageExtractor,
    CoverageSettings,
)
from mkdata.makeup.coverage_training import CoverageExample, train_coverage
from mkdata.render.filters import gaussian_blur2d
from mkdata.synthetic import skin_albedo
from mkdata.uv.layout import rasterize_layout

TINY = str(Path(__file__).resolve().parents[1] / "data" / "tiny-pipeline.toml")
BLUSH = torch.tensor([0.75, 0.2, 0.25])


@pytest.fixture(scope="module")
def raster(layout):
    return rasterize_layout(layout, 64)


def _blush(bare: torch.Tensor, raster, opacity: float) -> tuple[torch.Tensor, torch.Tensor]:
    """A pink blush over the cheeks of a bare albedo: (painted albedo, (3, N, N) coverage)."""
    cheeks = gaussian_blur2d(raster.masks["cheeks"].float()[None, None], 1.5)[0, 0]
    o = (opacity * cheeks * raster.covered).clamp(0, 1)
    painted = (1 - o) * bare + o * BLUSH[:, None, None]
    coverage = torch.zeros_like(bare)
    coverage[PRODUCTS.index("blush")] = o
    return painted, coverage


def _faces(raster, seeds, opacity=0.3):
    out = []
    for seed in seeds:
        bare = skin_albedo(raster, np.random.default_rng(seed))
        vis = torch.ones(bare.shape[-2:])
        out.append(CoverageExample(bare, vis, torch.zeros_like(bare), f"f{seed}", False))
        painted, cov = _blush(bare, raster, opacity)
        out.append(CoverageExample(painted, vis, cov, f"f{seed}", True))
    return out


# 2,000 steps: at 800 this net still sat on its starting plateau (no blush found, no change from
# its removal head) with torch 2.13.0+cu130 on an AVX-512 CPU, though earlier CI machines had
# seen it leave; the float order decides when it leaves, and by 2,000 it has with both the
# +cu130 and the +cpu build here
SMALL = CoverageSettings(uv_size=32, width=8, steps=2000, batch_size=6, lr=1e-3)
#: SMALL's final loss (the median of its last 50 steps) below which a training has left its
#: starting plateau, where it finds no blush and its removal head changes nothing (about 0.31)
PLATEAU_LOSS = 0.2


@pytest.fixture(scope="module")
def trained(raster):
    """Trained at one thread, on any machine: the thread count sets the float order, and with it
    the network. (At lr 3e-3 this small net found the blush at 2 threads and collapsed to "no
    makeup anywhere" at 1; at 1e-3 it finds it at both.)"""
    from tests.threads import held_threads

    with held_threads(1):
        return train_coverage(_faces(raster, range(6)), raster, SMALL, about={"test": True})


def test_it_learns_a_blush_on_faces_it_did_not_see_and_leaves_bare_ones_bare(raster, trained):
    extractor = CoverageExtractor(trained)
    cheeks = raster.masks["cheeks"]
    blush = PRODUCTS.index("blush")
    for example in _faces(raster, (100, 101)):
        found = extractor.coverage(example.albedo, raster, example.visibility)[blush]
        if example.painted:
            truth = example.coverage[blush]
            recall = float(torch.minimum(found, truth)[cheeks].sum() / truth[cheeks].sum())
            assert recall > 0.6, recall
        else:
            assert float(found[raster.masks["skin"]].mean()) < 0.02
    assert trained["about"]["faces"] == 6 and trained["about"]["painted"] == 6


def test_a_checkpoint_carries_the_natural_colours_of_its_own_bare_faces(raster, trained):
    from mkdata.makeup.natural_colours import default_natural_colours
    from mkdata.makeup.training import measure_natural_colours

    examples = _faces(raster, range(6))
    bare = [(e.albedo, raster, e.visibility) for e in examples if not e.painted]
    expected = measure_natural_colours(bare)
    extractor = CoverageExtractor(trained)
    assert extractor.prior.natural.lip_test_mean == expected.lip_test_mean
    assert extractor.prior.natural.faces == 6
    assert extractor.prior.natural.lip_log_mean != default_natural_colours().lip_log_mean
    assert trained["about"]["natural_colours"] == "measured on its 6 bare faces"
    # a checkpoint without them (older, or fewer than five bare faces) has the shipped ones
    older = dict(trained, natural=None)
    assert CoverageExtractor(older).prior.natural == default_natural_colours()
    for bad in ({"lip_log_mean": [1, 2]}, [1, 2, 3], "natural"):
        with pytest.raises(ConfigError, match="bad natural colours"):
            CoverageExtractor(dict(trained, natural=bad))


def test_a_checkpoint_carries_a_bare_skin_subspace_of_its_own_bare_faces(raster, trained):
    from mkdata.makeup.coverage import SUBSPACE_COMPONENTS

    bare = [e.albedo for e in _faces(raster, range(6)) if not e.painted]
    extractor = CoverageExtractor(trained)
    space = extractor.subspace_prior.bare_subspace
    face = raster.covered
    # its mean is the mean bare albedo over the face, and it keeps at most half the faces
    mean = torch.stack(bare).mean(0)
    assert torch.allclose(space.mean[:, face], mean[:, face], atol=1e-5)
    assert float(space.mean[:, ~face].abs().max()) == 0
    assert space.basis.shape == (min(SUBSPACE_COMPONENTS, 3), 3, raster.size, raster.size)
    assert "3 components" in trained["about"]["bare_subspace"]
    # a checkpoint without one (older, or fewer than five bare faces) has none
    assert CoverageExtractor(dict(trained, bare_subspace=None)).subspace_prior is None
    few = train_coverage(_faces(raster, range(2)), raster, replace(SMALL, steps=1))
    assert few["bare_subspace"] is None
    # a malformed one is a one-line error
    broken = dict(trained["bare_subspace"], basis=torch.zeros(2, 3, 8, 8))
    with pytest.raises(ConfigError, match=r"bad bare-skin subspace \(basis is \(2, 3, 8, 8\)"):
        CoverageExtractor(dict(trained, bare_subspace=broken))
    with pytest.raises(ConfigError, match="bad bare-skin subspace"):
        CoverageExtractor(dict(trained, bare_subspace="lips"))


def test_the_bare_lips_under_a_lipstick_come_from_the_subspace_of_the_bare_faces(raster, trained):
    """Bare faces whose lips all have one natural colour, far from the skin tone times the
    population's lip ratio: under a dense lipstick the subspace knows that colour, the skin-tone
    field does not."""
    from mkdata.makeup.coverage_training import _bare_subspace_of

    lips = raster.masks["lips"]
    natural = torch.tensor([0.30, 0.16, 0.20])
    rng = np.random.default_rng(5)

    def bare_face(seed):
        b = skin_albedo(raster, np.random.default_rng(seed))
        b[:, lips] = natural[:, None] * float(0.9 + 0.2 * rng.random())
        return b

    ones = torch.ones(raster.size, raster.size)
    bare = [
        CoverageExample(bare_face(100 + k), ones, torch.zeros(3, *ones.shape), f"b{k}", False)
        for k in range(8)
    ]
    state = dict(
        trained,
        # the prior's lip test finds it; the bare skin from the prior, not the removal head
        settings={**trained["settings"], "lips": "prior", "bare": "prior"},
        bare_subspace=_bare_subspace_of(bare, raster).to_dict(),
    )
    face = bare_face(300)
    painted = face.clone()
    painted[:, lips] = 0.15 * face[:, lips] + 0.85 * torch.tensor([0.55, 0.02, 0.06])[:, None]
    with_subspace = CoverageExtractor(state).extract(painted, raster)
    without = CoverageExtractor(dict(state, bare_subspace=None)).extract(painted, raster)
    assert float((1 - with_subspace.alpha[0])[lips].mean()) > 0.5  # the lipstick was found

    def error(made):
        return float((made.bare[:, lips] - face[:, lips]).abs().mean())

    assert error(with_subspace) < 0.5 * error(without), (error(with_subspace), error(without))
    assert error(with_subspace) < 0.03


def test_the_extraction_blends_back_exactly_and_removes_the_blush(raster, trained):
    extractor = CoverageExtractor(trained)
    bare = skin_albedo(raster, np.random.default_rng(200))
    painted, _ = _blush(bare, raster, 0.35)
    made = extractor.extract(painted, raster)
    face = raster.covered
    blend = made.alpha * made.bare + (1 - made.alpha) * made.makeup
    assert torch.allclose(blend[:, face], painted[:, face], atol=1e-4)
    assert float(made.alpha.min()) >= 0 and float(made.alpha.max()) <= 1
    cheeks = raster.masks["cheeks"]
    before = (painted - bare)[:, cheeks].abs().mean()
    after = (made.bare - bare)[:, cheeks].abs().mean()
    assert after < 0.5 * before, (float(after), float(before))


def test_the_removal_head_gives_the_bare_skin_under_a_blush_on_faces_it_did_not_see(
    raster, trained
):
    """Known answer: the bare albedo under a blush of unseen faces, and bare faces left as they
    are."""
    extractor = CoverageExtractor(trained, bare="network")
    cheeks, face = raster.masks["cheeks"], raster.covered
    for example in _faces(raster, (110, 111), opacity=0.35):
        made = extractor.extract(example.albedo, raster, example.visibility)
        blend = made.alpha * made.bare + (1 - made.alpha) * made.makeup
        assert torch.allclose(blend[:, face], example.albedo[:, face], atol=1e-4)
        if example.painted:
            truth = skin_albedo(raster, np.random.default_rng(int(example.face[1:])))
            nothing = float((example.albedo - truth)[:, cheeks].abs().mean())
            error = float((made.bare - truth)[:, cheeks].abs().mean())
            assert error < 0.5 * nothing, (error, nothing)
        else:
            _, change = extractor.predict(example.albedo, raster, example.visibility)
            assert float(change[:, face].abs().mean()) < 0.02
            assert float((made.bare - example.albedo)[:, face].abs().mean()) < 0.01


def test_by_default_the_bare_skin_is_the_mean_of_the_head_and_the_prior(raster, trained):
    extractor = CoverageExtractor(trained)
    assert extractor.settings.bare == "mean" == trained["settings"]["bare"]
    bare = skin_albedo(raster, np.random.default_rng(130))
    painted, _ = _blush(bare, raster, 0.35)
    made = extractor.extract(painted, raster)
    network = CoverageExtractor(trained, bare="network").extract(painted, raster)
    prior = CoverageExtractor(trained, bare="prior").extract(painted, raster)
    assert torch.equal(made.alpha, prior.alpha) and torch.equal(made.alpha, network.alpha)
    # where the blush is dense enough to solve the makeup colour and nothing was clamped
    dense = (made.alpha[0] < 0.95) & raster.masks["cheeks"]
    for m in (made.makeup, network.makeup):
        dense &= ((m > 0.01) & (m < 0.99)).all(0)
    assert int(dense.sum()) > 20
    mean = 0.5 * (network.bare + prior.bare)
    assert torch.allclose(made.bare[:, dense], mean[:, dense], atol=1e-4)
    blend = made.alpha * made.bare + (1 - made.alpha) * made.makeup
    face = raster.covered
    assert torch.allclose(blend[:, face], painted[:, face], atol=1e-4)


def test_checkpoints_without_the_removal_head_extract_as_with_bare_prior(raster, trained):
    painted, _ = _blush(skin_albedo(raster, np.random.default_rng(120)), raster, 0.35)
    older = dict(trained, net={k: v for k, v in trained["net"].items() if "removal" not in k})
    old = CoverageExtractor(older)
    assert old.settings.bare == "prior" and old.net.removal_out is None
    prior = CoverageExtractor(trained, bare="prior").extract(painted, raster)
    assert torch.equal(old.extract(painted, raster).bare, prior.bare)
    head = CoverageExtractor(trained).extract(painted, raster)
    assert not torch.equal(head.bare, prior.bare)
    for bare in ("network", "mean"):
        with pytest.raises(ConfigError, match="no removal head"):
            CoverageExtractor(older, bare=bare)
    with pytest.raises(ConfigError, match="bare must be one of mean, network, prior"):
        CoverageExtractor(trained, bare="subspace")


def test_the_lips_come_from_the_prior_or_the_network_as_the_checkpoint_says(raster, trained):
    from mkdata.makeup.prior_extractor import PriorExtractor

    bare = skin_albedo(raster, np.random.default_rng(300))
    lips = raster.masks["lips"]
    red = torch.tensor([0.55, 0.05, 0.08])[:, None]
    painted = bare.clone()
    painted[:, lips] = 0.2 * bare[:, lips] + 0.8 * red  # a dense red lipstick
    prior = PriorExtractor().extract(painted, raster)
    assert float(1 - prior.alpha[0, lips].mean()) > 0.5  # the whole-lip test finds it
    assert trained["settings"]["lips"] == "agree"  # the default of CoverageSettings
    hybrid = CoverageExtractor(trained, lips="prior", bare="prior").extract(painted, raster)
    assert torch.allclose(hybrid.alpha[0, lips], prior.alpha[0, lips])
    # the colour too, up to the skin tone under it (fitted without the network's cheeks)
    assert float((hybrid.makeup[:, lips] - prior.makeup[:, lips]).abs().max()) < 0.05
    # the cheeks' coverage is the network's either way, where its lipstick channel (allowed two
    # texels past the lips, then upsampled) does not reach
    network = CoverageExtractor(trained, lips="network")
    reach = network.coverage(painted, raster)[PRODUCTS.index("lipstick")] > 0
    cheeks = raster.masks["cheeks"] & ~lips & ~reach
    assert int(cheeks.sum()) > 0.6 * int(raster.masks["cheeks"].sum())
    assert torch.equal(network.extract(painted, raster).alpha[0, cheeks], hybrid.alpha[0, cheeks])
    found = network.coverage(painted, raster).amax(0)  # every product's channel, lips too
    # alpha is stored as 1 - coverage: the same up to the rounding of 1 - (1 - x)
    alpha = network.extract(painted, raster).alpha[0, lips]
    assert torch.allclose(1 - alpha, found[lips], rtol=0, atol=1e-6)
    # "agree": the whole-lip test counts only where the network sees some lipstick too
    import mkdata.makeup.coverage as coverage_module

    agree = CoverageExtractor(trained)
    lipstick = network.coverage(painted, raster)[PRODUCTS.index("lipstick")]
    assert float(lipstick[lips].mean()) < coverage_module.LIP_AGREEMENT  # it saw no lipstick
    assert torch.equal(agree.extract(painted, raster).alpha, network.extract(painted, raster).alpha)
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(coverage_module, "LIP_AGREEMENT", 0.0)
        both = 1 - agree.extract(painted, raster).alpha[0, lips]
    assert torch.allclose(both, torch.maximum(found[lips], 1 - prior.alpha[0, lips]))
    # a checkpoint from before the setting keeps its network lips; a bad value is refused
    old = dict(trained, settings={k: v for k, v in trained["settings"].items() if k != "lips"})
    assert CoverageExtractor(old).settings.lips == "network"
    with pytest.raises(ConfigError, match="lips must be one of"):
        CoverageExtractor(trained, lips="both")
    with pytest.raises(ConfigError, match="lips must be one of"):
        CoverageSettings(lips="")


def test_the_eye_surrounds_take_the_prior_s_eye_test_too_with_eyes_union(raster, trained):
    """The blush-trained network sees no eyeshadow; with ``eyes = "union"`` the coverage over
    the eye surrounds is texel by texel the larger of its and the prior's, the rest is as with
    ``"network"``, and the blend stays exact."""
    from mkdata.makeup.prior_extractor import PriorExtractor

    bare = skin_albedo(raster, np.random.default_rng(310))
    eyes = raster.masks["eye_surrounds"] & raster.covered
    plum = torch.tensor([0.25, 0.08, 0.2])[:, None]
    painted = bare.clone()
    painted[:, eyes] = 0.4 * bare[:, eyes] + 0.6 * plum  # a dense plum eyeshadow
    extractor = CoverageExtractor(trained)
    # the prior's eye test, with the natural colours of the checkpoint's own bare faces
    assert isinstance(extractor.prior, PriorExtractor)
    prior = 1 - extractor.prior.extract(painted, raster).alpha[0]
    assert float(prior[eyes].mean()) > 0.3  # it finds the eyeshadow
    assert trained["settings"]["eyes"] == "union"  # the default
    assert extractor.settings.eyes == "union"
    network = CoverageExtractor(trained, eyes="network").extract(painted, raster)
    union = extractor.extract(painted, raster)
    found = 1 - network.alpha[0]
    assert float(found[eyes].mean()) < 0.5 * float(prior[eyes].mean())  # the network misses it
    assert torch.allclose(1 - union.alpha[0, eyes], torch.maximum(found[eyes], prior[eyes]))
    rest = raster.covered & ~raster.masks["eye_surrounds"]
    assert torch.equal(union.alpha[0, rest], network.alpha[0, rest])
    blend = union.alpha * union.bare + (1 - union.alpha) * union.makeup
    assert torch.allclose(blend[:, raster.covered], painted[:, raster.covered], atol=1e-4)
    # the bare skin under it moves towards the unpainted eyelids
    assert float((union.bare - bare)[:, eyes].abs().mean()) < float(
        (network.bare - bare)[:, eyes].abs().mean()
    )
    # a checkpoint from before the setting keeps the network's eyeshadow alone
    old = dict(trained, settings={k: v for k, v in trained["settings"].items() if k != "eyes"})
    assert CoverageExtractor(old).settings.eyes == "network"
    assert torch.equal(CoverageExtractor(old).extract(painted, raster).alpha, network.alpha)
    with pytest.raises(ConfigError, match="eyes must be one of"):
        CoverageExtractor(trained, eyes="prior")


def test_a_checkpoint_file_round_trips_and_bad_ones_are_one_line_errors(raster, trained, tmp_path):
    from mkdata.steps.extract import load_extractor

    path = save_checkpoint(tmp_path / "coverage.pt", trained)
    loaded = load_extractor(str(path))
    assert isinstance(loaded, CoverageExtractor) and loaded.name == "coverage:coverage.pt"
    albedo = skin_albedo(raster, np.random.default_rng(5))
    assert torch.equal(
        loaded.coverage(albedo, raster), CoverageExtractor(trained).coverage(albedo, raster)
    )
    # another layout, a truncated file, a file of code
    other = dict(trained, uv_layout="flame2020")
    with pytest.raises(ConfigError, match="layout"):
        CoverageExtractor(other).extract(albedo, raster)
    broken = tmp_path / "broken.pt"
    broken.write_bytes(path.read_bytes()[:100])
    with pytest.raises(ConfigError, match="broken.pt"):
        load_extractor(str(broken))
    marker = tmp_path / "pwned"

    class Payload:
        def __reduce__(self):
            import os

            return (os.system, (f"touch {marker}",))

    evil = tmp_path / "evil.pt"
    torch.save({"format": "mkdata-coverage-v1", "net": Payload()}, evil)
    with pytest.raises(ConfigError, match="refused unread"):
        load_extractor(str(evil))
    assert not marker.exists()


def test_training_needs_bare_and_painted_faces(raster):
    faces = _faces(raster, (1,))
    with pytest.raises(ConfigError, match="bare faces and painted"):
        train_coverage([e for e in faces if e.painted], raster, SMALL)


def test_train_coverage_from_the_cli_paints_runs_and_is_used_by_extract(portraits, tmp_path):
    folder = tmp_path / "bare"
    folder.mkdir()
    shutil.copy(portraits["grace_hopper"], folder / "hopper.jpg")
    ckpt = tmp_path / "coverage.pt"
    args = ["train", "coverage", str(folder), "-o", str(ckpt), "--pipeline", TINY]
    result = CliRunner().invoke(app, [*args, "--looks", "1", "--steps", "3"])
    assert result.exit_code == 0, result.output
    work = tmp_path / "coverage-cases"
    assert (work / "hopper-bare" / "materials.exr").is_file()
    assert (work / "hopper-wide0" / "materials.exr").is_file()  # the wide painter by default
    # the painted opacity went into UV space over the product's region
    from mkdata.apps.portrait import load_portrait
    from mkdata.config import load_pipeline
    from mkdata.evaluation.painted_looks import painted_examples

    examples, about = painted_examples(folder, work, config=load_pipeline(TINY), looks=1)
    assert [e.painted for e in examples] == [False, True] and about["look_seed"] == 1
    assert about["painter"] == "wide"
    raster = load_portrait(work / "hopper-wide0", require_makeup=False).raster
    lips = examples[1].coverage[PRODUCTS.index("lipstick")]
    inside = lips[raster.masks["lips"]].sum() / lips.sum()
    # (0.25: the wide painter's lipstick opacity is drawn from 0.3-0.95, the evaluation's 0.55-0.9)
    assert float(inside) > 0.7 and float(lips.max()) > 0.25
    assert float(examples[0].coverage.abs().max()) == 0
    # the checkpoint is an extractor
    result = CliRunner().invoke(
        app, ["extract", str(work / "hopper-wide0"), "--extractor", str(ckpt)]
    )
    assert result.exit_code == 0, result.output
    # bad input: one line, before any work
    result = CliRunner().invoke(app, ["train", "coverage", str(tmp_path / "none"), "-o", "x.pt"])
    assert result.exit_code == 2 and "not a folder" in result.output
    faceless = tmp_path / "faceless"
    faceless.mkdir()
    noise = np.random.default_rng(0).integers(0, 255, (160, 160, 3), dtype=np.uint8)
    Image.fromarray(noise).save(faceless / "noise.png")
    result = CliRunner().invoke(
        app, ["train", "coverage", str(faceless), "-o", str(tmp_path / "f.pt"), "--pipeline", TINY]
    )
    assert result.exit_code == 2 and "no portrait here could be painted and run" in result.output
    assert not (tmp_path / "f.pt").exists()
    result = CliRunner().invoke(app, [*args, "--painter", "uv"])
    assert result.exit_code == 2 and "unknown painter 'uv'" in result.output
    assert not (work / "hopper-uv0").exists()
    result = CliRunner().invoke(app, [*args, "--lips", "both", "--work", str(tmp_path / "w")])
    assert result.exit_code == 2 and "lips must be one of agree, prior, network" in result.output
    result = CliRunner().invoke(app, [*args, "--bare", "subspace", "--work", str(tmp_path / "w")])
    assert result.exit_code == 2 and "bare must be one of mean, network, prior" in result.output
    result = CliRunner().invoke(app, [*args, "--eyes", "prior", "--work", str(tmp_path / "w")])
    assert result.exit_code == 2 and "eyes must be one of network, union" in result.output
    bad = [*args, "--removal-target", "render", "--work", str(tmp_path / "w")]
    result = CliRunner().invoke(app, bad)
    assert (
        result.exit_code == 2 and "removal_target must be one of photo, bare_run" in result.output
    )
    assert not (tmp_path / "w").exists()
    assert CoverageExtractor(ckpt).settings.bare == "mean"  # the default, with its removal head
    assert CoverageExtractor(ckpt).settings.removal_target == "photo"
    # --training-seed draws another network from the same runs, and the checkpoint says which
    other = tmp_path / "seed7.pt"
    again = ["train", "coverage", str(folder), "-o", str(other), "--pipeline", TINY]
    again += ["--looks", "1", "--steps", "3", "--work", str(work), "--training-seed", "7"]
    result = CliRunner().invoke(app, again)
    assert result.exit_code == 0, result.output
    first, second = CoverageExtractor(ckpt), CoverageExtractor(other)
    assert (first.settings.seed, second.settings.seed) == (0, 7)
    weights = [e.net.state_dict()["removal_out.weight"] for e in (first, second)]
    assert not torch.equal(*weights)
    # one face: fewer than five bare faces keep the shipped natural colours, as the file says
    assert CoverageExtractor(ckpt).about["natural_colours"].startswith("the shipped ones")
    # two painters on the same faces: the bare run and the wide look are reused, the evaluation's
    # look (seed 0) is added; the bare face is one example, not two
    mixed = tmp_path / "mixed.pt"
    stamp = (work / "hopper-wide0" / "geometry.json").stat().st_mtime_ns
    mix = ["--painter", "wide:1", "--painter", "eval:1:0", "--steps", "3", "--work", str(work)]
    result = CliRunner().invoke(app, [*args[:-4], "-o", str(mixed), "--pipeline", TINY, *mix])
    assert result.exit_code == 0, result.output
    assert (work / "hopper-look0" / "materials.exr").is_file()
    assert (work / "hopper-wide0" / "geometry.json").stat().st_mtime_ns == stamp
    info = CoverageExtractor(mixed).about
    assert (info["examples"], info["painted"], info["painter"]) == (3, 2, "wide+eval")
    assert info["painters"] == [
        {"painter": "wide", "looks_per_face": 1, "look_seed": 1},
        {"painter": "eval", "looks_per_face": 1, "look_seed": 0},
    ]


def test_painter_specs_parse_with_defaults_and_bad_ones_are_one_line_errors():
    from mkdata.errors import MkdataError
    from mkdata.evaluation.painted_looks import parse_painters

    assert parse_painters(["wide"], 4, 1) == [("wide", 4, 1)]
    assert parse_painters(["wide", "eval:1:0"], 4, 1) == [("wide", 4, 1), ("eval", 1, 0)]
    assert parse_painters(["wide:2", "wide:2:7"], 4, 1) == [("wide", 2, 1), ("wide", 2, 7)]
    for bad, reason in (
        (["uv"], "unknown painter"),
        (["wide:1:2:3"], "unknown painter"),
        (["wide:x"], "whole numbers"),
        (["eval:0"], ">= 1"),
        (["wide:2", "wide:3"], "named twice"),
        ([], "no painter"),
    ):
        with pytest.raises(MkdataError, match=reason):
            parse_painters(bad, 4, 1)


def test_several_collections_train_one_network_with_their_faces_kept_apart(
    raster, tmp_path, monkeypatch
):
    """``mkdata train coverage A B``: each folder's runs in its own subfolder of the work folder,
    its faces named after it (two collections with a file name in common stay two faces), one
    record per collection; the same folder twice is a one-line error before any run."""
    import mkdata.evaluation.painted_looks as painted_looks

    calls = []

    def fake_mixed(folder, work, painters, **kwargs):
        calls.append((Path(folder).name, Path(work)))
        kwargs["progress"](1, 2, "f1-bare")
        return _faces(raster, (1,)), {"folder": str(folder), "painter": "wide", "skipped": 1}

    monkeypatch.setattr(painted_looks, "mixed_examples", fake_mixed)
    monkeypatch.setattr(painted_looks, "bare_portraits", lambda folder: ["a.jpg"])
    a, b = tmp_path / "mt", tmp_path / "ladn"
    a.mkdir(), b.mkdir()
    seen = []
    examples, about = painted_looks.collection_examples(
        [a, b],
        tmp_path / "work",
        [("wide", 1, 1)],
        config=None,
        progress=lambda done, total, name: seen.append((done, total, name)),
    )
    assert calls == [("mt", tmp_path / "work" / "0-mt"), ("ladn", tmp_path / "work" / "1-ladn")]
    assert [e.face for e in examples] == ["0-mt/f1", "0-mt/f1", "1-ladn/f1", "1-ladn/f1"]
    assert seen == [(1, 4, "0-mt/f1-bare"), (3, 4, "1-ladn/f1-bare")]
    assert about["skipped"] == 2 and [c["folder"] for c in about["collections"]] == [str(a), str(b)]
    # two faces named f1, one per collection: both bare faces count
    state = train_coverage(examples, raster, replace(SMALL, steps=2), about=about)
    assert state["about"]["faces"] == 2
    # one folder: the work folder itself, the faces as they are
    calls.clear()
    examples, _ = painted_looks.collection_examples(
        [a], tmp_path / "work", [("wide", 1, 1)], config=None, progress=lambda *a: None
    )
    assert calls == [("mt", tmp_path / "work")] and examples[0].face == "f1"
    with pytest.raises(MkdataError, match="folder given twice"):
        painted_looks.collection_examples([a, tmp_path / "." / "mt"], tmp_path, [], config=None)


def test_the_removal_head_learns_the_target_it_is_told(raster):
    """With ``removal_target = "photo"`` the head reaches each painted face's B* (here a skin
    darker than its bare run under the cheeks, as when a run puts the makeup's shade into its
    shading), with ``"bare_run"`` the bare run's albedo; old checkpoints say ``bare_run``."""
    from tests.threads import held_threads

    cheeks = raster.masks["cheeks"] & raster.covered
    faces = []
    for e in _faces(raster, range(4)):
        photo_bare = None
        if e.painted:
            bare = next(b.albedo for b in faces if b.face == e.face and not b.painted)
            photo_bare = bare * (1 - 0.3 * cheeks.float())
        faces.append(replace(e, photo_bare=photo_bare))
    errors, untouched = {}, []
    for e in faces[1:4:2]:  # what no change at all leaves: (to B*, to the bare run)
        bare = next(b.albedo for b in faces if b.face == e.face and not b.painted)
        untouched += [float((e.albedo - g)[:, cheeks].abs().mean()) for g in (e.photo_bare, bare)]
    for target in ("photo", "bare_run"):
        # this 8-wide net sometimes stays on its starting plateau (it finds nothing and changes
        # nothing: a final loss about 0.31, against 0.04-0.08 once it has left): with seed 0 at
        # 2,000 steps it did for "photo" on AVX2 CPUs and not on AVX-512 ones, as the float
        # order decides. What is tested is the target, not the seed, so a net still there is
        # trained again from the next seed
        for seed in range(3):
            with held_threads(1):
                settings = replace(SMALL, removal_target=target, seed=seed)
                state = train_coverage(faces, raster, settings)
            if state["about"]["final_loss"] < PLATEAU_LOSS:
                break
        assert state["about"]["final_loss"] < PLATEAU_LOSS, (target, state["about"])
        extractor = CoverageExtractor(state, bare="network")
        assert extractor.settings.removal_target == target
        for e in faces[1:4:2]:
            made = extractor.extract(e.albedo, raster, e.visibility)
            bare = next(b.albedo for b in faces if b.face == e.face and not b.painted)
            errors[target] = errors.get(target, []) + [
                float((made.bare - goal)[:, cheeks].abs().mean()) for goal in (e.photo_bare, bare)
            ]
    for target, own in (("photo", 0), ("bare_run", 1)):
        mine, other = errors[target][own::2], errors[target][1 - own :: 2]
        assert all(a < 0.5 * b for a, b in zip(mine, other)), errors
        assert all(a < 0.75 * b for a, b in zip(mine, untouched[own::2])), (errors, untouched)
    older = dict(
        state, settings={k: v for k, v in state["settings"].items() if k != "removal_target"}
    )
    assert CoverageExtractor(older).settings.removal_target == "bare_run"


def test_a_training_keeps_its_thread_count_when_other_processes_take_seats(raster, monkeypatch):
    """A training computes with the threads it started with and records them: another mkdata
    process taking a CPU seat mid-training (which makes the per-portrait loops rebalance) does
    not change them, so the same examples and settings give the same network bit for bit."""
    from mkdata import runtime

    faces = _faces(raster, range(3))
    quick = replace(SMALL, steps=12)
    monkeypatch.setattr(runtime, "_cores", lambda: 2)
    monkeypatch.setattr(runtime._SHARE, "fixed", None)  # a share that follows the seats
    monkeypatch.setattr(runtime._SHARE, "checked", 0.0)
    before = torch.get_num_threads()
    try:
        torch.set_num_threads(2)
        runtime._SHARE.current = 2
        calls = iter(range(1_000_000))

        def seats_now():  # a second process arrives once the training has started
            return 1 if next(calls) == 0 else 2

        monkeypatch.setattr(runtime._SHARE, "handle", object())
        monkeypatch.setattr(runtime._SHARE, "seats", seats_now)
        runtime.rebalance()
        assert torch.get_num_threads() == 2  # one seat: both cores
        runtime._SHARE.checked = 0.0  # a rebalance in the training would act at once
        first = train_coverage(faces, raster, quick)
        assert torch.get_num_threads() == 2 and first["about"]["threads"] == 2
        runtime._SHARE.checked = 0.0
        runtime.rebalance()
        assert torch.get_num_threads() == 1  # the loops that do rebalance see the second seat
        torch.set_num_threads(2)
        second = train_coverage(faces, raster, quick)
    finally:
        torch.set_num_threads(before)
    assert all(torch.equal(first["net"][k], second["net"][k]) for k in first["net"])


def test_flipped_examples_teach_the_other_side_of_the_face(raster):
    """With ``flip = 1`` every example is mirrored: a blush painted on the left cheeks only is
    learned on the right cheeks (albedo, targets and removal change mirrored together; the UV
    layout is its own mirror image). ``flip`` out of [0, 1] is a one-line error."""
    from tests.threads import held_threads

    def left_blush_faces(seeds):
        out = []
        for seed in seeds:
            bare = skin_albedo(raster, np.random.default_rng(seed))
            vis = torch.ones(bare.shape[-2:])
            out.append(CoverageExample(bare, vis, torch.zeros_like(bare), f"f{seed}", False))
            painted, coverage = _blush(bare, raster, 0.3)
            left = raster.masks["left_cheek"].float()
            painted = left * painted + (1 - left) * bare
            out.append(CoverageExample(painted, vis, coverage * left, f"f{seed}", True))
        return out

    with held_threads(1):
        state = train_coverage(left_blush_faces(range(6)), raster, replace(SMALL, flip=1.0))
    extractor = CoverageExtractor(state)
    blush = PRODUCTS.index("blush")
    bare, painted = left_blush_faces([100])
    mirrored = [t.flip(-1) for t in (painted.albedo, painted.coverage, bare.albedo)]
    found = extractor.coverage(mirrored[0], raster, painted.visibility)[blush]
    right = raster.masks["right_cheek"]
    truth = mirrored[1][blush]
    recall = float(torch.minimum(found, truth)[right].sum() / truth[right].sum())
    assert recall > 0.6, recall
    assert float(found[raster.masks["left_cheek"]].mean()) < 0.05
    made = extractor.extract(mirrored[0], raster, painted.visibility)
    left_as_is = float((mirrored[0] - mirrored[2])[:, right].abs().mean())
    assert float((made.bare - mirrored[2])[:, right].abs().mean()) < 0.5 * left_as_is
    with pytest.raises(ConfigError, match="flip"):
        CoverageSettings(flip=1.5)


def test_natural_mix_gives_a_face_another_face_s_colours_relative_to_its_skin_tone():
    """D' = D exp(w (log(D_k / F_k) - log(D / F))): where w = 1 the albedo over its skin field is
    the donor's (F D_k / F_k), where w = 0 it is the face's own to the last bit, and halfway the
    geometric mean of the two."""
    from mkdata.makeup.coverage_training import natural_mix

    g = torch.Generator().manual_seed(3)
    albedo, field, donor, donor_field = (
        0.1 + 0.6 * torch.rand(3, 8, 8, generator=g) for _ in "abcd"
    )
    where = torch.zeros(8, 8)
    where[:, :3] = 1.0
    where[:, 3:5] = 0.5
    mixed = natural_mix(albedo, field, donor, donor_field, where)
    moved = field * donor / donor_field
    torch.testing.assert_close(mixed[:, :, :3], moved[:, :, :3].clamp(0, 1), rtol=1e-5, atol=1e-6)
    halfway = torch.sqrt(albedo * moved).clamp(0, 1)
    torch.testing.assert_close(mixed[:, :, 3:5], halfway[:, :, 3:5], rtol=1e-5, atol=1e-6)
    assert torch.equal(mixed[:, :, 5:], albedo[:, :, 5:])


def test_mix_bare_shows_each_bare_face_with_another_bare_face_s_colours(raster, monkeypatch):
    """With ``mix_bare = 1`` every bare example of a batch wears the natural colours of another
    of the training's bare faces (never its own, never a painted one), over one to three of the
    products' regions, and its target stays bare; with 0 none does. Out of [0, 1] is a one-line
    error."""
    import mkdata.makeup.coverage_training as training

    faces = _faces(raster, range(4))
    bare_albedos = [e.albedo for e in faces if not e.painted]
    calls = []
    real = training.natural_mix

    def spy(albedo, field, donor, donor_field, where):
        calls.append((albedo, donor, where))
        return real(albedo, field, donor, donor_field, where)

    monkeypatch.setattr(training, "natural_mix", spy)
    quick = replace(SMALL, steps=12, bare_share=0.5, mix_bare=1.0)
    train_coverage(faces, raster, quick)
    assert len(calls) > 12  # about half of the 72 examples drawn

    def which(albedo):
        size = albedo.shape[-1]
        small = [F.interpolate(b[None], size=(size, size), mode="area")[0] for b in bare_albedos]
        return [i for i, b in enumerate(small) if torch.equal(b, albedo)]

    regions = F.interpolate(
        torch.stack([raster.masks[n].float() for n in ("lips", "eye_surrounds", "cheeks")])[None],
        size=(quick.uv_size,) * 2,
        mode="area",
    )[0]
    for albedo, donor, where in calls:
        assert len(which(albedo)) == 1 and len(which(donor)) == 1
        assert which(albedo) != which(donor)
        covered = [float(where[r > 0.5].mean()) > 0.5 for r in regions]
        assert 1 <= sum(covered) <= 3
    calls.clear()
    train_coverage(faces, raster, replace(quick, mix_bare=0.0))
    assert calls == []
    with pytest.raises(ConfigError, match="mix_bare"):
        CoverageSettings(mix_bare=-0.1)
