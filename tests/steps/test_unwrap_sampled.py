"""Which texels the photo vouches for (UVTexture.sampled): only with a label-map mask."""

from __future__ import annotations

import pytest

from mkdata.config import load_pipeline
from mkdata.steps.unwrap import unwrap_portrait


@pytest.fixture(scope="module")
def detector():
    from mkdata.geometry.mediapipe_backend import MediaPipeFaceMesh

    d = MediaPipeFaceMesh()
    yield d
    d.close()


def test_without_a_label_map_nothing_is_vouched_for(portraits, detector):
    u = unwrap_portrait(portraits["astronaut"], config=load_pipeline("preview"), detector=detector)
    assert u.mask_source.kind == "mesh" and u.texture.sampled is None


def test_with_a_label_map_grazing_and_border_texels_are_sampled(shared_data, detector):
    root = shared_data / "mt-sample"
    image = next(
        p
        for p in sorted((root / "images" / "makeup").glob("*.png"))
        if (root / "segs" / "makeup" / p.name).exists()
    )
    u = unwrap_portrait(
        image,
        config=load_pipeline("preview"),
        detector=detector,
        mask_path=root / "segs" / "makeup" / image.name,
    )
    sampled, vis, covered = u.texture.sampled, u.texture.visibility, u.raster.covered
    assert sampled is not None and not bool((sampled & ~covered).any())
    assert bool(sampled[vis > 0].all())  # every texel with any visibility is one the photo shows
    extra = sampled & (vis == 0)  # grazing or on the eroded mask border: kept by the completion
    assert int(extra.sum()) > 0 and int(extra.sum()) < 0.2 * int(sampled.sum())
