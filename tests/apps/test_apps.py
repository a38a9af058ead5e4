"""Transfer, editing and export on decomposed public-domain portraits (tiny pipeline)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from mkdata.apps.edit import edit_makeup, load_lighting
from mkdata.apps.portrait import load_portrait
from mkdata.apps.transfer import region_weight, transfer_makeup
from mkdata.cli import app
from mkdata.errors import ConfigError, SchemaError

TINY = str(Path(__file__).resolve().parents[1] / "data" / "tiny-pipeline.toml")
runner = CliRunner()


@pytest.fixture(scope="module")
def runs(tmp_path_factory, portraits):
    """mkdata run folders of both portraits; the astronaut wears a synthetic look first."""
    from mkdata.config import load_pipeline
    from mkdata.demo import LOOKS, wear_look
    from mkdata.io.images import save_png_srgb
    from mkdata.pipeline import run_portrait, write_run

    root = tmp_path_factory.mktemp("runs")
    config = load_pipeline(TINY)
    made_up = root / "astronaut_look.png"
    image, _ = wear_look(portraits["astronaut"], LOOKS["astronaut"][1], config)
    save_png_srgb(made_up, image)
    folders = {}
    for name, path in (("hopper", portraits["grace_hopper"]), ("astronaut", made_up)):
        folders[name] = root / name
        write_run(run_portrait(path, config=config), folders[name], config=config)
    return folders


def test_transfer_keeps_the_source_illumination(runs):
    source, reference = load_portrait(runs["hopper"]), load_portrait(runs["astronaut"])
    result = transfer_makeup(source, reference)
    bare = source.layer("bare")
    expected = (
        result.alpha * bare + (1 - result.alpha) * reference.layer("makeup")
    ) * source.raster.covered
    torch.testing.assert_close(result.albedo, expected)
    torch.testing.assert_close(
        result.texture, result.albedo * source.layer("diffuse_shading") + source.layer("specular")
    )
    assert torch.equal(result.alpha, reference.layer("alpha"))
    assert result.image.shape == source.image.linear.shape
    # only the lips: no makeup far from them
    lips = transfer_makeup(source, reference, regions=["lips"])
    far = region_weight(source.raster, ["lips"])[0] < 1e-3
    assert torch.all(lips.alpha[0][far] == 1)
    with pytest.raises(ConfigError, match="unknown regions"):
        transfer_makeup(source, reference, regions=["nails"])


def test_sigma_one_removes_the_makeup_exactly_and_zero_keeps_it(runs):
    portrait = load_portrait(runs["astronaut"])
    removed = edit_makeup(portrait, sigma=1.0)
    assert torch.equal(removed.alpha, torch.ones_like(removed.alpha))
    assert torch.equal(removed.albedo, portrait.layer("bare"))
    assert torch.equal(removed.diffuse_shading, portrait.layer("diffuse_shading"))
    kept = edit_makeup(portrait)
    torch.testing.assert_close(
        kept.albedo * portrait.raster.covered,
        portrait.layer("albedo") * portrait.raster.covered,
        atol=4e-3,
        rtol=0,
    )
    stronger = edit_makeup(portrait, sigma=-0.3)
    assert (stronger.alpha <= kept.alpha).all() and (stronger.alpha < kept.alpha).any()


def test_relight_with_its_own_lighting_reproduces_the_shading(runs, tmp_path):
    portrait = load_portrait(runs["hopper"])
    own = load_lighting(str(runs["hopper"] / "lighting.json"))
    same = edit_makeup(portrait, relight=own)
    face = portrait.raster.covered
    torch.testing.assert_close(
        same.diffuse_shading[:, face], portrait.layer("diffuse_shading")[:, face], atol=5e-3, rtol=0
    )
    left = edit_makeup(portrait, relight=load_lighting("left"))
    assert torch.equal(left.albedo, same.albedo)
    assert (left.diffuse_shading - same.diffuse_shading)[:, face].abs().mean() > 0.02
    # another run's folder stands for its lighting.json
    assert torch.equal(load_lighting(str(runs["hopper"])), own)
    (tmp_path / "bad.json").write_text(json.dumps({"sh": [1, 2]}))
    with pytest.raises(ConfigError):
        load_lighting(str(tmp_path / "bad.json"))
    with pytest.raises(ConfigError, match="folder of a run"):
        load_lighting(str(tmp_path))  # a folder without lighting.json


@pytest.mark.parametrize("value", ["NaN", "Infinity", "1e30"])
def test_a_lighting_file_with_values_out_of_range_writes_nothing(runs, tmp_path, value):
    """NaN, infinity or 1e30 (infinite shading in float32) wrote NaN or infinite pixels."""
    lighting = tmp_path / "sh.json"
    own = json.loads((runs["hopper"] / "lighting.json").read_text())["sh_refined"]
    own[1][4] = "VALUE"
    lighting.write_text(json.dumps(own).replace('"VALUE"', value))
    with pytest.raises(ConfigError, match="finite and within"):
        load_lighting(str(lighting))
    out = tmp_path / "relit"
    result = runner.invoke(
        app, ["edit", str(runs["hopper"]), "--relight", str(lighting), "-o", str(out)]
    )
    assert result.exit_code == 2, result.output
    assert "sh.json" in result.output and not out.exists()


def test_bad_edit_options_fail_before_the_portrait_is_decomposed(portraits, tmp_path):
    out = tmp_path / "relit"
    result = runner.invoke(
        app, ["edit", str(portraits["grace_hopper"]), "--relight", "nowhere", "-o", str(out)]
    )
    assert result.exit_code == 2 and "no lighting 'nowhere'" in result.output
    assert not (out / "input").exists()
    for option, value, message in (("--scale", "-1", "--scale"), ("--t", "2", "--t")):
        result = runner.invoke(
            app, ["edit", str(portraits["grace_hopper"]), option, value, "-o", str(out)]
        )
        assert result.exit_code == 2 and message in result.output
        assert not (out / "input").exists()


def test_unknown_transfer_regions_fail_before_anything_is_decomposed(portraits, tmp_path):
    out = tmp_path / "moved"
    args = [str(portraits["grace_hopper"]), str(portraits["astronaut"]), "-o", str(out)]
    result = runner.invoke(app, ["transfer", *args, "--regions", "lips,nails"])
    assert result.exit_code == 2 and "unknown regions ['nails']" in result.output
    assert not (out / "source").exists() and not (out / "reference").exists()
    (tmp_path / "model.npz").write_bytes(b"not a model")
    result = runner.invoke(app, ["transfer", *args, "--model", str(tmp_path / "model.npz")])
    assert result.exit_code == 2 and "model.npz" in result.output
    assert not (out / "source").exists()


def test_a_preset_light_takes_the_portraits_colour_and_level(runs):
    portrait = load_portrait(runs["hopper"])
    face = portrait.raster.covered
    own = portrait.layer("diffuse_shading")[:, face].mean(1)
    white = load_lighting("left")
    matched = load_lighting("left", like=portrait)
    # the same light, each colour channel scaled
    scale = matched / white
    torch.testing.assert_close(scale, scale[:, :1].expand_as(scale))
    assert not torch.allclose(scale[:, 0], scale[0, 0].expand(3))  # the photo's light is tinted
    relit = edit_makeup(portrait, relight=matched)
    torch.testing.assert_close(relit.diffuse_shading[:, face].mean(1), own, rtol=1e-4, atol=0)
    # its direction is the preset's, not the photo's: the shading changes across the face
    assert (relit.diffuse_shading - portrait.layer("diffuse_shading"))[:, face].abs().mean() > 0.02
    # a lighting file is used as it is
    path = str(runs["hopper"] / "lighting.json")
    assert torch.equal(load_lighting(path, like=portrait), load_lighting(path))


def test_lerp_ends_are_the_two_makeups(runs):
    a, b = load_portrait(runs["astronaut"]), load_portrait(runs["hopper"])
    start = edit_makeup(a, lerp=b, t=0.0)
    torch.testing.assert_close(start.alpha, a.layer("alpha"))
    end = edit_makeup(a, lerp=b, t=1.0)
    torch.testing.assert_close(end.alpha, b.layer("alpha"))


def test_lerp_towards_a_run_of_another_texture_size_resamples_it_as_transfer_does(runs):
    """`edit --lerp` of a preview run towards an eg2023 run said "the two portraits have
    different texture sizes" (naming neither); transfer resampled. The other portrait's makeup
    and alpha are area-resampled to this one's size."""
    from dataclasses import replace

    import torch.nn.functional as F

    a, b = load_portrait(runs["astronaut"]), load_portrait(runs["hopper"])
    size = b.layer("alpha").shape[-1]
    larger = replace(
        b,
        layers={
            name: F.interpolate(layer[None], scale_factor=2, mode="nearest")[0]
            for name, layer in b.layers.items()
        },
    )
    # nearest doubling then area halving is the identity: the same edit as with b itself
    assert larger.layer("alpha").shape[-1] == 2 * size
    torch.testing.assert_close(
        edit_makeup(a, lerp=larger, t=0.5).alpha, edit_makeup(a, lerp=b, t=0.5).alpha
    )
    other = replace(b, attributes={**b.attributes, "mkdata:uv_layout": "flame2020"})
    with pytest.raises(ConfigError, match="different UV spaces"):
        edit_makeup(a, lerp=other)


def test_a_folder_mixing_two_photos_results_is_refused_when_read(runs, tmp_path):
    import shutil

    mixed = tmp_path / "mixed"
    shutil.copytree(runs["hopper"], mixed)
    shutil.copy(runs["astronaut"] / "geometry.json", mixed / "geometry.json")
    with pytest.raises(SchemaError, match="mixes two photos' results"):
        load_portrait(mixed)


def test_export_obj_and_glb_reload_with_uvs(runs, tmp_path):
    import trimesh

    from mkdata.apps.export import export_mesh

    portrait = load_portrait(runs["astronaut"])
    files = export_mesh(portrait, tmp_path / "face.obj", variant="bare")
    assert {p.suffix for p in files} >= {".obj", ".png", ".mtl"}
    mesh = trimesh.load(tmp_path / "face.obj", process=False)
    assert len(mesh.vertices) == len(portrait.view.vertices)
    assert mesh.visual.uv.shape == (len(mesh.vertices), 2)
    assert mesh.visual.material.image.size == (128, 128)
    export_mesh(portrait, tmp_path / "face.glb")
    scene = trimesh.load(tmp_path / "face.glb")
    glb = next(iter(scene.geometry.values()))
    assert len(glb.faces) == len(portrait.view.layout.triangles)
    assert glb.visual.material.baseColorTexture.size == (128, 128)
    with pytest.raises(ConfigError):
        export_mesh(portrait, tmp_path / "face.fbx")
    with pytest.raises(ConfigError, match="name a .obj or .glb file") as raised:
        export_mesh(portrait, tmp_path / "face")
    assert raised.value.path == str(tmp_path / "face")
    # --format against the file's own extension: an OBJ's text in a .glb opens nowhere
    with pytest.raises(ConfigError, match="--format obj does not match") as raised:
        export_mesh(portrait, tmp_path / "other.glb", file_format="obj")
    assert raised.value.path == str(tmp_path / "other.glb")
    assert not list(tmp_path.glob("other*"))
    export_mesh(portrait, tmp_path / "face.mesh", file_format="glb")  # no extension of its own
    assert trimesh.load(tmp_path / "face.mesh", file_type="glb").geometry


def test_an_export_that_fails_half_way_leaves_no_file_cut_short(runs, tmp_path, monkeypatch):
    """A DCC tool may read the textures while the export is written again: each file is written
    beside its path and renamed over it, so a failure (a full disk) leaves the old file, no
    debris."""
    import os

    from mkdata.apps.export import export_mesh

    portrait = load_portrait(runs["astronaut"])
    out, other = tmp_path / "out", tmp_path / "other"
    before = {p.name: p.read_bytes() for p in export_mesh(portrait, out / "face.obj")}
    bare = {
        p.name: p.read_bytes() for p in export_mesh(portrait, other / "face.obj", variant="bare")
    }
    assert before.keys() == bare.keys() and before["material_0.png"] != bare["material_0.png"]
    seen_old_texture = False
    real_fsync = os.fsync
    for failing in (1, 2, 3):  # the disk fills on the obj, the texture or the mtl, in some order
        export_mesh(portrait, out / "face.obj")
        calls = []

        def fail(fd, failing=failing):
            calls.append(fd)
            if len(calls) == failing:
                raise OSError("No space left on device")
            real_fsync(fd)

        monkeypatch.setattr(os, "fsync", fail)
        with pytest.raises(OSError, match="No space"):
            export_mesh(portrait, out / "face.obj", variant="bare")
        monkeypatch.undo()
        after = {p.name: p.read_bytes() for p in out.iterdir()}
        assert after.keys() == before.keys()  # no temporary file left
        assert all(after[name] in (before[name], bare[name]) for name in after)  # none cut short
        if after["material_0.png"] == before["material_0.png"]:
            seen_old_texture = True
    assert seen_old_texture  # the failure on the texture's write left the old texture


def test_cli_transfer_edit_export_and_errors(runs, tmp_path):
    result = runner.invoke(
        app,
        [
            "transfer",
            str(runs["hopper"]),
            str(runs["astronaut"]),
            "-o",
            str(tmp_path / "t"),
            "--regions",
            "lips,eyes",
        ],
    )
    assert result.exit_code == 0, result.output
    assert (tmp_path / "t" / "transfer.png").is_file() and (
        tmp_path / "t" / "transfer.exr"
    ).is_file()
    result = runner.invoke(
        app,
        [
            "edit",
            str(runs["astronaut"]),
            "-o",
            str(tmp_path / "e"),
            "--sigma",
            "0.5",
            "--sequence",
            "3",
        ],
    )
    assert result.exit_code == 0, result.output
    assert (tmp_path / "e" / "removal.png").is_file()
    result = runner.invoke(
        app, ["export", str(runs["astronaut"]), "-o", str(tmp_path / "x" / "face.glb")]
    )
    assert result.exit_code == 0, result.output
    empty = tmp_path / "empty"
    empty.mkdir()
    result = runner.invoke(app, ["edit", str(empty), "-o", str(tmp_path / "e2")])
    assert result.exit_code == 2 and "materials.exr" in result.output
    # --t without --lerp would blend towards nothing: one line, nothing written
    result = runner.invoke(
        app, ["edit", str(runs["hopper"]), "-o", str(tmp_path / "e3"), "--t", "0.3"]
    )
    assert result.exit_code == 2 and "give --lerp OTHER too" in result.output, result.output
    assert not (tmp_path / "e3").exists()
    with pytest.raises(SchemaError):
        load_portrait(empty)


def test_an_edit_that_changes_nothing_returns_the_photo_to_the_last_bit(runs, tmp_path):
    from PIL import Image

    portrait = load_portrait(runs["astronaut"])
    for mode in ("auto", "delta", "ratio"):
        same = edit_makeup(portrait, sigma=0.0, composite=mode)
        assert not same.changed.any()
        assert np.array_equal(same.image, portrait.image.linear)
    result = runner.invoke(
        app, ["edit", str(runs["astronaut"]), "-o", str(tmp_path / "e"), "--sigma", "0"]
    )
    assert result.exit_code == 0, result.output
    written = np.asarray(Image.open(tmp_path / "e" / "edited.png").convert("RGB"))
    assert np.array_equal(written, portrait.image.srgb8)
    # the full re-render is still there on request, and it changes the face
    render = edit_makeup(portrait, sigma=0.0, composite="render")
    assert render.changed.mean() > 0.02


def test_removal_changes_only_the_pixels_of_made_up_texels(runs, tmp_path):
    from PIL import Image

    from mkdata.render.render_back import texture_at_pixels

    portrait = load_portrait(runs["astronaut"])
    removed = edit_makeup(portrait, sigma=1.0)
    coverage, _ = texture_at_pixels(1 - portrait.layer("alpha"), portrait.view)
    made_up = portrait.view.full_size(coverage)[0].numpy() > 0
    # soft edge: the change is bled outwards by the feather radius at the silhouette only
    assert removed.changed.any()
    assert not (removed.changed & ~_dilate(made_up, 8)).any()
    inside = (
        portrait.view.full_size(
            texture_at_pixels(torch.ones(1, 128, 128), portrait.view)[1].float()[None]
        )[0].numpy()
        > 0
    )
    assert not (removed.changed & ~made_up & _erode(inside, 8)).any()
    # the photo outside the change is untouched in the written PNG too
    result = runner.invoke(
        app, ["edit", str(runs["astronaut"]), "-o", str(tmp_path / "r"), "--sigma", "1"]
    )
    assert result.exit_code == 0, result.output
    written = np.asarray(Image.open(tmp_path / "r" / "edited.png").convert("RGB"))
    assert np.array_equal(written[~removed.changed], portrait.image.srgb8[~removed.changed])
    assert (written[removed.changed] != portrait.image.srgb8[removed.changed]).any()
    result = runner.invoke(
        app, ["edit", str(runs["astronaut"]), "-o", str(tmp_path / "bad"), "--composite", "paste"]
    )
    assert (
        result.exit_code == 2 and "--composite" in result.output and not (tmp_path / "bad").exists()
    )


def test_delta_composite_applies_the_render_change(runs):
    portrait = load_portrait(runs["astronaut"])
    removed = edit_makeup(portrait, sigma=1.0)
    kept = edit_makeup(portrait, sigma=0.0, composite="render")
    gone = edit_makeup(portrait, sigma=1.0, composite="render")
    # inside the face, delta = photo + (render after - render before)
    inner = removed.changed & (gone.image != kept.image).any(-1)
    expected = np.clip(portrait.image.linear + gone.image - kept.image, 0, 1)
    assert np.abs(removed.image[inner] - expected[inner]).max() < 1e-4


def _inner_face(portrait, margin=8):
    """(H, W) bool: pixels of the face at least ``margin`` pixels inside its silhouette."""
    from mkdata.render.render_back import texture_at_pixels

    n = portrait.layer("albedo").shape[-1]
    covered = texture_at_pixels(torch.ones(1, n, n), portrait.view)[1].float()
    return _erode(portrait.view.full_size(covered[None])[0].numpy() > 0, margin)


def test_relighting_multiplies_what_the_texture_missed(runs):
    """Known answer: a photo that is the render of the texture T times a reflectance the texture
    lacks (a dark band, like a glasses frame; fine dark speckle, like brow hair). Relit by the
    ratio, the photo is the render of T' times that reflectance again; the difference adds the
    skin's change onto the dark pixels instead."""
    from mkdata.render.composite import RATIO_FLOOR, RATIO_MAX, composite_edit
    from mkdata.render.render_back import render_back, texture_at_pixels

    portrait = load_portrait(runs["hopper"])
    relit = edit_makeup(portrait, relight=load_lighting("left"))
    original = edit_makeup(portrait).texture
    photo = portrait.photo()
    inner = torch.from_numpy(_inner_face(portrait))
    rows = torch.nonzero(inner.any(1))[:, 0]
    reflectance = torch.ones(photo.shape[1:])
    middle = int(rows.float().mean())
    reflectance[middle - 3 : middle + 3] = 0.15
    speckle = torch.rand(photo.shape[1:], generator=torch.Generator().manual_seed(0)) < 0.1
    reflectance[speckle] = 0.4
    seen = render_back(original.clamp(0, 1), portrait.view, photo).image * reflectance
    truth = render_back(relit.texture.clamp(0, 1), portrait.view, photo).image * reflectance
    ratio = composite_edit(seen, relit.texture, original, portrait.view, mode="ratio").image
    delta = composite_edit(seen, relit.texture, original, portrait.view, mode="delta").image
    # the ratio is exact inside the face but where it is clamped (RATIO_MAX: a texel far
    # darker before than after)
    new, _ = texture_at_pixels(relit.texture.clamp(0, 1), portrait.view)
    old, _ = texture_at_pixels(original.clamp(0, 1), portrait.view)
    gain = portrait.view.full_size(new / old.clamp(min=RATIO_FLOOR)).amax(0)
    exact = inner & (gain <= RATIO_MAX)
    assert exact.sum() > 0.99 * inner.sum()
    ratio_error = (ratio - truth).abs().amax(0)
    delta_error = (delta - truth).abs().amax(0)
    assert ratio_error[exact].max() < 1e-4
    dark = exact & (reflectance < 1)
    assert delta_error[dark].mean() > 10 * max(float(ratio_error[dark].mean()), 1e-4)
    # auto: the light's change as a ratio; the same pixels as composite_edit's ratio
    auto = edit_makeup(portrait, relight=load_lighting("left"))
    alone = composite_edit(photo, relit.texture, original, portrait.view, mode="ratio").image
    assert np.array_equal(auto.image, alone.permute(1, 2, 0).numpy())


def test_auto_composite_adds_the_makeup_and_multiplies_the_light(runs):
    from mkdata.render.composite import composite_edit

    portrait = load_portrait(runs["astronaut"])
    # makeup alone: auto is the difference, bit for bit
    assert np.array_equal(
        edit_makeup(portrait, sigma=1.0).image,
        edit_makeup(portrait, sigma=1.0, composite="delta").image,
    )
    # both: the removal under the photo's light (delta), then the new light over it (ratio)
    both = edit_makeup(portrait, sigma=1.0, relight=load_lighting("top"))
    removed = edit_makeup(portrait, sigma=1.0)
    unlit = removed.texture
    first = composite_edit(
        portrait.photo(), unlit, edit_makeup(portrait).texture, portrait.view, mode="delta"
    ).image
    second = composite_edit(first, both.texture, unlit, portrait.view, mode="ratio").image
    assert np.array_equal(both.image, second.permute(1, 2, 0).numpy())
    assert both.composite == "auto"
    assert not np.array_equal(both.image, removed.image)


def _dilate(mask, r):
    from scipy.ndimage import binary_dilation

    return binary_dilation(mask, iterations=r)


def _erode(mask, r):
    from scipy.ndimage import binary_erosion

    return binary_erosion(mask, iterations=r)


def test_the_photo_bare_albedo_gives_back_the_unpainted_photo_through_removal(runs):
    """Known answer for the removal head's training target B* = D + map(I - I') / S: composited
    as ``edit --sigma 1`` composites B, it turns the photo I' into I on the face (up to the
    resampling to UV and back), and it is D itself, to the last bit, where I = I'."""
    from mkdata.evaluation.painted_looks import photo_bare_albedo
    from mkdata.render.composite import composite_edit

    portrait = load_portrait(runs["hopper"])
    photo = portrait.image.linear
    inner = _inner_face(portrait, margin=12)
    ys, xs = np.nonzero(inner)
    cy, cx, r = ys.mean(), xs.mean(), 0.25 * (ys.max() - ys.min())
    yy, xx = np.mgrid[: photo.shape[0], : photo.shape[1]]
    blob = np.exp(-((yy - cy) ** 2 + (xx - cx) ** 2) / (2 * (r / 2) ** 2))
    blob[blob < 1e-3] = 0  # a change with a support: a painted layer has one
    unpainted = np.clip(photo + blob[..., None] * np.array([0.06, 0.03, 0.02]), 0, 1)
    unpainted = unpainted.astype(photo.dtype)
    bare = photo_bare_albedo(portrait, unpainted, photo)
    albedo = portrait.layer("albedo")
    shading, specular = portrait.layer("diffuse_shading"), portrait.layer("specular")
    image = (
        composite_edit(
            portrait.photo(), bare * shading + specular, albedo * shading + specular, portrait.view
        )
        .image.permute(1, 2, 0)
        .numpy()
    )
    changed = inner & (blob > 0)
    nothing = np.sqrt(((photo[changed] - unpainted[changed]) ** 2).mean())
    removed = np.sqrt(((image[changed] - unpainted[changed]) ** 2).mean())
    assert removed < 0.25 * nothing, (removed, nothing)
    # far from the change, B* is D and the photo keeps its pixels
    untouched = inner & ~_dilate(blob > 0, 6)
    assert np.array_equal(image[untouched], photo[untouched])
    from mkdata.evaluation.painted_looks import uv_map

    unchanged = uv_map(portrait, blob) == 0
    assert unchanged.float().mean() > 0.5
    assert torch.equal(bare[:, unchanged], albedo[:, unchanged])


def test_edit_and_transfer_amounts_are_checked_and_clamped(runs):
    from mkdata.apps.edit import removal_sequence

    source, reference = load_portrait(runs["hopper"]), load_portrait(runs["astronaut"])
    # more than the reference's opacity: 1 - A' = amount (1 - A), clamped to [0, 1]
    stronger = transfer_makeup(source, reference, amount=2.5)
    expected = (1 - 2.5 * (1 - reference.layer("alpha"))).clamp(0, 1)
    torch.testing.assert_close(stronger.alpha, expected)
    assert float(stronger.alpha.min()) >= 0 and float(stronger.alpha.max()) <= 1
    for bad in (float("nan"), -0.5):
        with pytest.raises(ConfigError, match="--amount must be a finite number >= 0"):
            transfer_makeup(source, reference, amount=bad)
    with pytest.raises(ConfigError, match="--sigma must be a finite number"):
        edit_makeup(source, sigma=float("nan"))
    with pytest.raises(ConfigError, match="--sequence must be >= 2"):
        removal_sequence(source, 1)


def test_a_broken_run_folder_is_one_line_naming_the_file(runs, tmp_path):
    """A run folder is user input to edit, transfer and export: a corrupt geometry.json or
    lighting.json, a layer with NaN, a mesh of the wrong size are refused before any edit."""
    import shutil

    from mkdata.io.exr import read_exr, write_exr

    def broken(name, change):
        folder = tmp_path / name
        shutil.copytree(runs["hopper"], folder)
        change(folder)
        return folder

    def edit_json(file, change):
        def apply(folder):
            data = json.loads((folder / file).read_text())
            change(data)
            (folder / file).write_text(json.dumps(data))

        return apply

    def nan_layer(folder):
        exr = read_exr(folder / "materials.exr")
        layers = dict(exr.layers)
        layers["bare"] = layers["bare"].copy()
        layers["bare"][10, 10, 0] = np.nan
        write_exr(folder / "materials.exr", layers, kind="materials", attributes=exr.attributes)

    cases = [
        (
            "not-json",
            lambda f: (f / "geometry.json").write_text("{oops"),
            "geometry.json: not readable JSON",
        ),
        (
            "no-vertices",
            edit_json("geometry.json", lambda d: d.pop("vertices")),
            "missing 'vertices'",
        ),
        (
            "few-vertices",
            edit_json(
                "geometry.json",
                lambda d: d.update(vertices=d["vertices"][:10], normals=d["normals"][:10]),
            ),
            "10 vertices, where the UV layout",
        ),
        (
            "bad-lighting",
            lambda f: (f / "lighting.json").write_text("["),
            "lighting.json: not readable JSON",
        ),
        ("nan-layer", nan_layer, "layer 'bare' holds NaN"),
    ]
    for name, change, message in cases:
        folder = broken(name, change)
        with pytest.raises(SchemaError, match=message):
            load_portrait(folder)
        out = tmp_path / f"{name}-edited"
        result = runner.invoke(app, ["edit", str(folder), "--sigma", "1", "-o", str(out)])
        lines = [line for line in result.output.splitlines() if line.strip()]
        assert result.exit_code == 2 and len(lines) == 1 and message in lines[0], result.output
        assert not (out / "edited.png").exists()


def test_a_datasets_sample_folder_stands_for_its_build(runs, tmp_path):
    """``DATASET/samples/ID`` holds its build in ``BUILD-HASH/``: edit, transfer, export and
    --relight take the sample's folder; with two builds there, the error names them."""
    import shutil

    from mkdata.errors import SchemaError

    sample = tmp_path / "samples" / "0123abcd"
    shutil.copytree(runs["astronaut"], sample / "d109dc3cf1-18f372858b966303")
    portrait = load_portrait(sample)
    assert portrait.folder == sample / "d109dc3cf1-18f372858b966303"
    direct = load_portrait(runs["astronaut"])
    assert np.array_equal(edit_makeup(portrait, sigma=1).image, edit_makeup(direct, sigma=1).image)
    assert torch.equal(load_lighting(str(sample)), load_lighting(str(runs["astronaut"])))
    shutil.copytree(runs["astronaut"], sample / "aaaaaaaaaa-0000000000000000")
    with pytest.raises(SchemaError, match="2 builds of this sample here"):
        load_portrait(sample)
    with pytest.raises(SchemaError, match="no materials.exr here"):
        load_portrait(tmp_path)


def test_a_run_folder_finds_its_photo_from_another_directory(portraits, tmp_path, monkeypatch):
    """``mkdata run photos/p.jpg -o run`` records the photo's absolute path, so an edit started
    in another directory finds it; a folder that recorded a relative path (written before)
    says why it is not found."""
    import shutil

    (tmp_path / "photos").mkdir()
    shutil.copy(portraits["grace_hopper"], tmp_path / "photos" / "p.jpg")
    monkeypatch.chdir(tmp_path)
    result = runner.invoke(app, ["run", "photos/p.jpg", "-o", "run", "--pipeline", TINY])
    assert result.exit_code == 0, result.output
    record = json.loads((tmp_path / "run" / "geometry.json").read_text())
    assert record["image"] == str(tmp_path / "photos" / "p.jpg")
    (tmp_path / "elsewhere").mkdir()
    monkeypatch.chdir(tmp_path / "elsewhere")
    result = runner.invoke(app, ["edit", str(tmp_path / "run"), "--sigma", "0", "-o", "out"])
    assert result.exit_code == 0, result.output
    assert (tmp_path / "elsewhere" / "out" / "edited.png").is_file()
    record["image"] = "photos/p.jpg"  # as folders written before recorded it
    (tmp_path / "run" / "geometry.json").write_text(json.dumps(record))
    result = runner.invoke(app, ["edit", str(tmp_path / "run"), "--sigma", "0", "-o", "out2"])
    assert result.exit_code == 2
    assert "photos/p.jpg of this folder is gone (a relative path" in " ".join(result.output.split())
