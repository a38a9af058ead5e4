"""End-to-end CLI runs, with outputs validated against schemas/."""

from __future__ import annotations

import json
from pathlib import Path

import jsonschema
import numpy as np
import pytest
from PIL import Image
from typer.testing import CliRunner

from mkdata.cli import app
from mkdata.io.exr import read_exr, validate_exr
from mkdata.resources import load_schema

runner = CliRunner()


@pytest.mark.parametrize("pipeline,size", [("preview", 256), ("eg2023", 512)])
def test_unwrap_writes_what_the_schemas_say(portraits, tmp_path, pipeline, size):
    result = runner.invoke(
        app, ["unwrap", str(portraits["grace_hopper"]), "-o", str(tmp_path), "--pipeline", pipeline]
    )
    assert result.exit_code == 0, result.output
    assert validate_exr(tmp_path / "uv.exr") == []
    exr = read_exr(tmp_path / "uv.exr")
    assert exr.layer("observed").shape == (size, size, 3)
    assert exr.attributes["mkdata:uv_layout"] == "mp468-v1"
    vis = exr.layer("visibility")[..., 0]
    assert 0.3 < float((vis > 0.5).mean()) < 0.8
    record = json.loads((tmp_path / "geometry.json").read_text())
    jsonschema.validate(record, load_schema("geometry-v1.schema.json"))
    assert record["faces_found"] == 1 and record["image_size"] == [600, 512]
    assert abs(record["pose"]["yaw_deg"]) < 15
    preview = Image.open(tmp_path / "uv.png")
    assert preview.size == (size, size) and preview.mode == "RGBA"
    assert Image.open(tmp_path / "sheet.png").width > 3 * 256


def test_a_folder_holding_another_photos_results_is_refused_before_any_work(portraits, tmp_path):
    """`mkdata unwrap B -o RUN_OF_A` replaced A's geometry.json and left A's materials beside it:
    every later edit of the folder mixed the two photos. A photo's own folder may be rerun."""
    out = tmp_path / "run"
    first = ["unwrap", str(portraits["grace_hopper"]), "-o", str(out), "--pipeline", "preview"]
    assert runner.invoke(app, first).exit_code == 0
    before = (out / "geometry.json").read_bytes()
    for command in ("unwrap", "decompose", "run"):
        result = runner.invoke(
            app, [command, str(portraits["astronaut"]), "-o", str(out), "--pipeline", "preview"]
        )
        assert result.exit_code == 2, result.output
        assert "holds the results of another photo" in result.output and "grace_hopper" in (
            result.output.replace("\n", "")
        )
    assert (out / "geometry.json").read_bytes() == before
    assert runner.invoke(app, first).exit_code == 0  # the same photo again


def test_unwrap_with_label_map_and_uv_size(shared_data, tmp_path):
    image = shared_data / "mt-sample" / "images" / "makeup" / "XMY-014.png"
    seg = shared_data / "mt-sample" / "segs" / "makeup" / "XMY-014.png"
    result = runner.invoke(
        app,
        [
            "unwrap",
            str(image),
            "-o",
            str(tmp_path),
            "--mask",
            str(seg),
            "--labels",
            "celebamask19",
            "--uv-size",
            "1024",
            "--pipeline",
            "preview",
        ],
    )
    assert result.exit_code == 0, result.output
    assert read_exr(tmp_path / "uv.exr").layer("observed").shape == (1024, 1024, 3)
    record = json.loads((tmp_path / "geometry.json").read_text())
    assert record["mask"] == {"kind": "labels", "path": str(seg), "labels": "celebamask19"}


def test_unwrap_with_an_obj_layout(portraits, shared_data, tmp_path):
    obj = shared_data / "mediapipe" / "canonical_face_model.obj"
    result = runner.invoke(
        app,
        [
            "unwrap",
            str(portraits["astronaut"]),
            "-o",
            str(tmp_path),
            "--uv-layout",
            str(obj),
            "--pipeline",
            "preview",
        ],
    )
    assert result.exit_code == 0, result.output
    exr = read_exr(tmp_path / "uv.exr")
    assert exr.attributes["mkdata:uv_layout"] == "obj:canonical_face_model.obj"
    assert float((exr.layer("visibility") > 0.5).mean()) > 0.1


def test_layout_export_round_trips_as_obj(tmp_path):
    import trimesh

    result = runner.invoke(app, ["layout", "export", str(tmp_path / "face.obj"), "--size", "256"])
    assert result.exit_code == 0, result.output
    mesh = trimesh.load(tmp_path / "face.obj", process=False)
    assert len(mesh.faces) == 852
    again = runner.invoke(
        app,
        ["unwrap", "x.jpg", "-o", str(tmp_path / "o"), "--uv-layout", str(tmp_path / "face.obj")],
    )
    assert (
        again.exit_code == 2 and "no such file" in again.output
    )  # the layout loaded; the image is missing
    from mkdata.uv.layout import load_layout

    exported = load_layout(tmp_path / "face.obj")
    np.testing.assert_allclose(exported.uv, load_layout().uv, atol=1e-6)
    # -o, as every other command takes its output; the file named once
    result = runner.invoke(app, ["layout", "export", "-o", str(tmp_path / "b.obj"), "--size", "64"])
    assert result.exit_code == 0, result.output
    assert (tmp_path / "b.obj").read_bytes().count(b"\nf ") == 852
    for args in ([], [str(tmp_path / "c.obj"), "-o", str(tmp_path / "d.obj")]):
        result = runner.invoke(app, ["layout", "export", *args])
        assert result.exit_code == 2 and "name the OBJ file once" in result.output


def test_unknown_options_fail_cleanly(portraits, tmp_path):
    result = runner.invoke(
        app, ["unwrap", str(portraits["astronaut"]), "-o", str(tmp_path), "--pipeline", "nope"]
    )
    assert result.exit_code == 2 and "unknown pipeline preset" in result.output
    result = runner.invoke(
        app, ["unwrap", str(portraits["astronaut"]), "-o", str(tmp_path), "--device", "tpu"]
    )
    assert result.exit_code == 2 and "--device" in result.output


def test_command_lists_give_each_command_one_unbroken_summary():
    # rich help keeps a docstring's single line breaks: the lists must not break where the
    # source wraps
    def commands(typer_app):
        yield from typer_app.registered_commands
        for group in typer_app.registered_groups:
            yield from commands(group.typer_instance)

    infos = list(commands(app))
    assert len(infos) > 20
    for info in infos:
        assert info.short_help and "\n" not in info.short_help, info.callback.__name__
    listing = runner.invoke(app, ["--help"], terminal_width=200).output
    assert "uv.png, sheet.png, geometry.json." in listing


def test_run_says_when_the_photo_held_more_faces(portraits, tmp_path):
    tiny = str(Path(__file__).resolve().parent / "data" / "tiny-pipeline.toml")
    photo = Image.open(portraits["grace_hopper"]).convert("RGB")
    pair = Image.new("RGB", (2 * photo.width, photo.height))
    pair.paste(photo, (0, 0))
    pair.paste(photo.resize((photo.width * 3 // 4, photo.height * 3 // 4)), (photo.width, 60))
    pair.save(tmp_path / "pair.png")
    for image, note in ((tmp_path / "pair.png", True), (portraits["grace_hopper"], False)):
        out = tmp_path / image.stem
        result = runner.invoke(app, ["run", str(image), "-o", str(out), "--pipeline", tiny])
        assert result.exit_code == 0, result.output
        assert ("2 faces found, the largest taken" in result.output) is note, result.output
        geometry = json.loads((out / "geometry.json").read_text())
        assert geometry["faces_found"] == (2 if note else 1)
        # the larger face, on the left, was taken
        assert geometry["box"][2] < photo.width


def test_run_finds_a_face_small_in_its_frame_and_its_sheets_show_the_face(portraits, tmp_path):
    """A half-body framing (the face about a tenth of the width) that FaceMesh alone misses: run
    finds it, and the teaser's photo panels show the face, not the whole frame."""
    tiny = str(Path(__file__).resolve().parent / "data" / "tiny-pipeline.toml")
    photo = Image.open(portraits["grace_hopper"]).convert("RGB")
    framed = Image.new("RGB", (4 * photo.width, 3 * photo.height), (110, 110, 110))
    framed.paste(photo, (3 * photo.width // 2, photo.height // 2))
    framed.save(tmp_path / "framed.png")
    result = runner.invoke(
        app, ["run", str(tmp_path / "framed.png"), "-o", str(tmp_path / "r"), "--pipeline", tiny]
    )
    assert result.exit_code == 0, result.output
    geometry = json.loads((tmp_path / "r" / "geometry.json").read_text())
    x0, y0, x1, y1 = geometry["box"]
    assert geometry["faces_found"] == 1 and (x1 - x0) < 0.1 * framed.width
    assert 1.5 * photo.width < x0 < x1 < 2.5 * photo.width  # where it was pasted
    # the input panel, 256 px high: the face's grown box (about 2.5 face widths by 2.5 face
    # heights, so about 220 px wide) instead of the whole frame (291 px)
    teaser = np.asarray(Image.open(tmp_path / "r" / "teaser.png").convert("RGB"))
    background = (teaser[22 + 128, 4:] == 24).all(axis=1)  # the sheet's gaps between tiles
    gap = np.convolve(background, np.ones(4), mode="valid") == 4
    width = int(np.argmax(gap))
    assert 150 < width < 260, width


def test_run_takes_the_texture_size_and_the_pixel_limit_as_decompose_does(portraits, tmp_path):
    tiny = str(Path(__file__).resolve().parent / "data" / "tiny-pipeline.toml")
    image = str(portraits["grace_hopper"])
    out = tmp_path / "run"
    result = runner.invoke(
        app, ["run", image, "-o", str(out), "--pipeline", tiny, "--uv-size", "256"]
    )
    assert result.exit_code == 0, result.output
    exr = read_exr(out / "materials.exr")
    assert exr.layer("albedo").shape == (256, 256, 3) and exr.layer("alpha").shape[:2] == (256, 256)
    refused = runner.invoke(
        app, ["run", image, "-o", str(tmp_path / "big"), "--pipeline", tiny, "--max-pixels", "1000"]
    )
    assert refused.exit_code == 2 and "grace_hopper.jpg" in refused.output, refused.output
    assert len(refused.output.strip().splitlines()) == 1
    assert not (tmp_path / "big" / "materials.exr").exists()
