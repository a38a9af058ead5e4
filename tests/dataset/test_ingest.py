"""Ingest: recipes, layout detection, sample ids, labels, splits and the problems of a source."""

from __future__ import annotations

import pytest

from mkdata.dataset.ingest import scan_source
from mkdata.dataset.recipes import detect_layout, load_recipe, recipe_names
from mkdata.errors import ConfigError


def test_every_shipped_recipe_loads():
    assert {"mt", "ladn", "celebamask-hq", "folder"} <= set(recipe_names())
    for name in recipe_names():
        assert load_recipe(name).name == name


def test_scan_reports_every_problem_and_builds_duplicates_once(source):
    ingest = scan_source(source)
    assert ingest.recipe.name == "mt"
    paths = {s.source_path: s for s in ingest.samples}
    # 2 originals + 2 flips + the broken file; the copy is a duplicate, the symlink is refused
    assert set(paths) == {
        "images/non-makeup/astronaut.png",
        "images/non-makeup/copy_of_hopper.png",
        "images/makeup/astronaut_flip.png",
        "images/makeup/grace_hopper_flip.png",
        "images/makeup/broken.png",
    }
    kinds = {p.kind for p in ingest.problems}
    assert {"duplicate", "mask_without_image", "symlink_outside", "image_without_mask"} <= kinds
    hopper = [s for s in ingest.samples if "hopper" in s.source_path and s.label == "non-makeup"]
    assert len(hopper) == 1 and len(hopper[0].duplicate_paths) == 1
    assert {hopper[0].source_path, *hopper[0].duplicate_paths} == {
        "images/non-makeup/copy_of_hopper.png",
        "images/non-makeup/grace_hopper.png",
    }
    assert not any("link_out" in s.source_path for s in ingest.samples)
    assert paths["images/makeup/astronaut_flip.png"].split == "test"
    assert paths["images/non-makeup/astronaut.png"].split == "all"
    assert paths["images/makeup/astronaut_flip.png"].label == "makeup"
    assert paths["images/non-makeup/astronaut.png"].label == "non-makeup"
    assert len(ingest.samples) == 5


def test_ids_are_content_hashes_stable_under_renames(source, tmp_path):
    before = {s.source_path.split("/")[-1]: s.id for s in scan_source(source).samples}
    (source / "images" / "makeup" / "astronaut_flip.png").rename(
        source / "images" / "makeup" / "renamed.png"
    )
    after = {s.source_path.split("/")[-1]: s.id for s in scan_source(source).samples}
    assert after["renamed.png"] == before["astronaut_flip.png"]
    assert len(set(before.values())) == len(before)


def test_detect_layout_tells_mt_ladn_and_folder_apart(source, tmp_path, portraits):
    assert detect_layout(source).name == "mt"
    ladn = tmp_path / "ladn"
    for label in ("makeup", "non-makeup"):
        (ladn / "images" / label).mkdir(parents=True)
        (ladn / "images" / label / "a.jpg").write_bytes(portraits["grace_hopper"].read_bytes())
    assert detect_layout(ladn).name == "ladn"
    plain = tmp_path / "plain"
    plain.mkdir()
    assert detect_layout(plain).name == "folder"


def test_a_user_recipe_and_a_labels_csv(tmp_path, portraits):
    root = tmp_path / "custom"
    (root / "pics" / "a").mkdir(parents=True)
    (root / "pics" / "a" / "one.jpg").write_bytes(portraits["grace_hopper"].read_bytes())
    (root / "pics" / "two.png").write_bytes(portraits["astronaut"].read_bytes())
    (root / "labels.csv").write_text("path,label,split\npics/two.png,makeup,test\n")
    recipe = tmp_path / "mine.toml"
    recipe.write_text(
        'name = "mine"\nimages = "pics"\nlabels_csv = "labels.csv"\n[classes]\na = "non-makeup"\n'
    )
    ingest = scan_source(root, recipe)
    got = {s.source_path: (s.label, s.split) for s in ingest.samples}
    assert got == {"pics/a/one.jpg": ("non-makeup", "all"), "pics/two.png": ("makeup", "test")}


def test_bad_recipes_and_sources_are_refused(tmp_path):
    with pytest.raises(ConfigError, match="unknown layout"):
        load_recipe("nope")
    bad = tmp_path / "bad.toml"
    bad.write_text('name = "bad"\n[classes]\nx = "glitter"\n')
    with pytest.raises(ConfigError, match="unknown labels"):
        load_recipe(bad)
    with pytest.raises(ConfigError, match="not a folder"):
        scan_source(tmp_path / "missing")


@pytest.mark.parametrize(
    "line, message",
    [
        ('images = "/etc"', "images must be a path inside the source"),
        ('images = "a/../.."', "images must be a path inside the source"),
        ("images = 5", "images must be a string, got 5"),
        ('labels = "nope"', "unknown label order 'nope'"),
        ('mask_suffixes = ".png"', "mask_suffixes must be a list of strings"),
        ('[splits]\ntest = "test.txt"', r"\[splits\] test must be a list of strings"),
        ('[splits]\ntest = ["../../etc/passwd"]', r"\[splits\] test must be a path inside"),
        ('[detect]\nrequire = "images"', r"\[detect\] require must be a list of strings"),
    ],
)
def test_a_recipe_value_of_the_wrong_kind_or_outside_the_root_is_refused(tmp_path, line, message):
    """A string where a list is wanted read as its letters (a split of one-letter files), and an
    absolute images folder was a ValueError traceback."""
    recipe = tmp_path / "r.toml"
    recipe.write_text(f'name = "r"\n{line}\n')
    with pytest.raises(ConfigError, match=message) as caught:
        load_recipe(recipe)
    assert caught.value.path == str(recipe)


def test_shared_samples_masks_and_label_orders(shared_data):
    mt = scan_source(shared_data / "mt-sample")
    assert mt.recipe.name == "mt" and len(mt.samples) == 84
    assert {s.mask_labels for s in mt.samples if s.mask_path} == {"celebamask19"}
    assert sum(s.label == "makeup" for s in mt.samples) == 53
    assert sum(p.kind == "mask_without_image" for p in mt.problems) == 30
    ladn = scan_source(shared_data / "ladn-sample")
    assert ladn.recipe.name == "ladn" and len(ladn.samples) == 42
    assert all(s.mask_path for s in ladn.samples)


def test_layout_folders_that_are_symlinks_out_of_the_source_are_refused(tmp_path, portraits):
    """The landed hole: images -> /elsewhere/images was read and catalogued."""
    import shutil

    from mkdata.dataset.ingest import scan_source
    from mkdata.errors import ConfigError

    elsewhere = tmp_path / "elsewhere" / "images" / "makeup"
    elsewhere.mkdir(parents=True)
    shutil.copy(portraits["grace_hopper"], elsewhere / "secret.jpg")
    source = tmp_path / "src"
    source.mkdir()
    (source / "images").symlink_to(tmp_path / "elsewhere" / "images")
    with pytest.raises(ConfigError, match="outside the source root"):
        scan_source(source, "mt")
    # the masks folder alone pointing out: the images are read, the masks refused with a problem
    inside = tmp_path / "src2"
    (inside / "images" / "makeup").mkdir(parents=True)
    shutil.copy(portraits["grace_hopper"], inside / "images" / "makeup" / "a.jpg")
    (tmp_path / "elsewhere" / "segs" / "makeup").mkdir(parents=True)
    (inside / "segs").symlink_to(tmp_path / "elsewhere" / "segs")
    ingest = scan_source(inside, "mt")
    assert len(ingest.samples) == 1 and ingest.samples[0].mask_path is None
    assert any(p.kind == "symlink_outside" for p in ingest.problems)
    # followed when asked: the images folder, and the masks folder
    followed = scan_source(source, "mt", follow_links=True)
    assert [s.source_path for s in followed.samples] == ["images/makeup/secret.jpg"]
    assert not followed.problems or all(p.kind != "symlink_outside" for p in followed.problems)
    followed = scan_source(inside, "mt", follow_links=True)
    assert not any(p.kind == "symlink_outside" for p in followed.problems)


def test_the_build_summary_counts_every_problem_in_words(source):
    import re

    import mkdata.dataset.ingest as ingest_module
    from mkdata.dataset.ingest import PROBLEM_WORDS, problem_count

    code = open(ingest_module.__file__).read()
    assert set(re.findall(r'Problem\(\s*"(\w+)"', code)) == set(PROBLEM_WORDS)
    assert set(scan_source(source).counts()["problems"]) <= set(PROBLEM_WORDS)
    assert problem_count("image_without_mask", 1) == (
        "1 image without a label map (the mesh mask is used)"
    )
    assert problem_count("duplicate", 2) == "2 duplicate images (built once)"


def test_a_run_folder_inside_a_source_is_skipped_and_a_lookalike_is_not(tmp_path, portraits):
    """The PNGs of an `mkdata run` folder (teaser, sheet, previews) are not portraits of the
    source; a folder whose geometry.json is someone else's is read as usual."""
    import json

    from mkdata.dataset.ingest import mkdata_output

    src = tmp_path / "src"
    for name, schema in (("run", "geometry-v1"), ("theirs", "something-else")):
        (src / name).mkdir(parents=True)
        (src / name / "teaser.png").write_bytes(portraits["grace_hopper"].read_bytes())
        (src / name / "geometry.json").write_text(json.dumps({"schema": schema}))
    (src / "broken").mkdir()
    (src / "broken" / "geometry.json").write_text("{not json")
    (src / "broken" / "a.png").write_bytes(portraits["astronaut"].read_bytes())
    assert mkdata_output(src / "run") == "geometry.json" and mkdata_output(src / "theirs") is None
    ingest = scan_source(src, "folder")
    assert sorted(s.source_path for s in ingest.samples) == ["broken/a.png", "theirs/teaser.png"]
    assert [(p.kind, p.path) for p in ingest.problems] == [("mkdata_output", "run")]
