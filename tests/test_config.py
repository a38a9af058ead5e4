"""Pipeline presets: lookup, validation, overrides and the config hash."""

from __future__ import annotations

import pytest

from mkdata.config import load_pipeline, preset_names
from mkdata.errors import ConfigError


def test_presets_ship():
    assert {"preview", "eg2023"} <= set(preset_names())
    assert load_pipeline("preview").uv_size == 256
    assert load_pipeline("eg2023").uv_size == 512


def test_hash_is_stable_and_tracks_settings(tmp_path):
    a, b = load_pipeline("preview"), load_pipeline("preview")
    assert a.config_hash == b.config_hash
    assert a.config_hash != load_pipeline("eg2023").config_hash
    custom = tmp_path / "custom.toml"
    custom.write_text('base = "preview"\nname = "custom"\n[unwrap]\ncos_min = 0.2\n')
    c = load_pipeline(custom)
    assert c.unwrap.cos_min == 0.2 and c.uv_size == 256 and c.config_hash != a.config_hash
    assert a.with_overrides(uv_size=512).config_hash != a.config_hash


def test_bad_presets(tmp_path):
    with pytest.raises(ConfigError, match="unknown pipeline preset"):
        load_pipeline("fastest")
    bad = tmp_path / "bad.toml"
    bad.write_text("[unwrap]\ncos_mni = 0.2\n")
    with pytest.raises(ConfigError, match="unknown key 'cos_mni'"):
        load_pipeline(bad)
    bad.write_text("[unwrap]\nuv_size = 300\n")
    with pytest.raises(ConfigError, match="uv_size must be one of"):
        load_pipeline(bad)
    with pytest.raises(
        ConfigError, match=r"^--uv-size must be one of \(128, 256, 512, 1024\), got 300$"
    ):
        load_pipeline("preview").with_overrides(uv_size=300)
    bad.write_text("[unwrap\n")
    with pytest.raises(ConfigError, match="invalid TOML"):
        load_pipeline(bad)


@pytest.mark.parametrize(
    "table, line, message",
    [
        ("refine", "lr = nan", r"\[refine\] lr must be a finite number > 0, got nan"),
        ("refine", "w_recons = inf", r"\[refine\] w_recons must be a finite number >= 0"),
        ("refine", "w_tv = -2", r"\[refine\] w_tv must be >= 0, got -2"),
        ("refine", "lr_decay = 0", r"\[refine\] lr_decay must be > 0 and <= 1"),
        ("refine", 'stage_lr = ["a"]', r"\[refine\] stage_lr must be numbers > 0"),
        ("refine", "stages = [[4, 10], [256, 5]]", r"\[refine\] stage sizes must be 8 to uv_size"),
        ("refine", "blur_kernel = 2.5", r"\[refine\] blur_kernel must be a whole number"),
        ("refine", "blur_kernel = 10", r"\[refine\] blur_kernel must be odd"),
        ("refine", "masked_pyramid = 1", r"\[refine\] masked_pyramid must be true or false"),
        ("coarse", "iterations = -5", r"\[coarse\] iterations must be >= 1, got -5"),
        ("coarse", 'lr = "fast"', r"\[coarse\] lr must be a number, got 'fast'"),
        ("coarse", "fit_size = 3", r"\[coarse\] fit_size must be >= 8"),
        ("detect", "max_faces = 0", r"\[detect\] max_faces must be >= 1"),
        ("unwrap", "cos_min = 2", r"\[unwrap\] cos_min must be >= 0 and < 1"),
        ("mask", "threshold = 0", r"\[mask\] threshold must be > 0"),
    ],
)
def test_a_preset_number_out_of_range_is_refused_with_its_table_and_key(
    tmp_path, table, line, message
):
    bad = tmp_path / "bad.toml"
    bad.write_text(f'base = "preview"\n[{table}]\n{line}\n')
    with pytest.raises(ConfigError, match=message) as caught:
        load_pipeline(bad)
    assert caught.value.path == str(bad)
    # the same table with a number in range loads
    good = tmp_path / "good.toml"
    good.write_text('base = "preview"\n[coarse]\niterations = 30\nlr = 1\n')
    assert load_pipeline(good).coarse.lr == 1


@pytest.mark.parametrize(
    "preset, config_hash, build",
    [
        ("preview", "5652d36d49311731", "d109dc3cf18202c5"),
        ("eg2023", "4265d2ba115b5d8b", "d1fae86bc0d26f0f"),
    ],
)
def test_hashes_of_the_shipped_presets_stay_what_datasets_recorded(preset, config_hash, build):
    """The config and build hashes of the shipped presets, as datasets built since 2026-12-16
    recorded them: a code change that moves them rebuilds every sample of every dataset. Change
    these values only with a change of what a sample's decomposition depends on."""
    from mkdata.dataset.provenance import build_hash

    config = load_pipeline(preset)
    assert config.config_hash == config_hash
    assert build_hash(config, "mp468-v1") == build


def test_settings_added_later_keep_the_hash_at_their_neutral_value(tmp_path):
    """A setting of HASH_NEUTRAL at its neutral value is left out of the hash, so the hash is what
    a mkdata without the setting computed (datasets and cached runs stay current); set, it
    counts."""
    import hashlib
    import json

    from mkdata.config import HASH_NEUTRAL

    preview = load_pipeline("preview")
    older = preview.resolved()
    for section, neutral in HASH_NEUTRAL.items():
        for key, value in neutral.items():
            assert older[section].pop(key) == value
    assert preview.hashed() == older
    text = json.dumps(older, sort_keys=True, separators=(",", ":"))
    assert preview.config_hash == hashlib.sha256(text.encode()).hexdigest()[:16]
    one = load_pipeline("preview-one-light")
    assert one.config_hash != preview.config_hash
    custom = tmp_path / "custom.toml"
    custom.write_text('base = "preview"\nname = "preview"\n[refine]\none_light_colour = true\n')
    assert load_pipeline(custom).config_hash not in (preview.config_hash, one.config_hash)


def test_mask_texture_threshold_is_read_checked_and_hashed(tmp_path):
    preview = load_pipeline("preview")
    assert preview.mask.texture_threshold == 0
    custom = tmp_path / "texture.toml"
    custom.write_text('base = "preview"\nname = "preview"\n[mask]\ntexture_threshold = 2.0\n')
    config = load_pipeline(custom)
    assert config.mask.texture_threshold == 2.0
    assert config.config_hash != preview.config_hash
    custom.write_text('base = "preview"\n[mask]\ntexture_threshold = -1\n')
    with pytest.raises(ConfigError, match="texture_threshold"):
        load_pipeline(custom)
