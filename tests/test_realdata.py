"""Detection and unwrap succeed on every image of the shared MT and LADN samples."""

from __future__ import annotations

import pytest

from mkdata.config import load_pipeline
from mkdata.steps.unwrap import unwrap_portrait

pytestmark = pytest.mark.realdata


@pytest.mark.parametrize("folder", ["mt-sample", "ladn-sample"])
def test_every_sample_image_unwraps(shared_data, detector, layout, folder):
    config = load_pipeline("preview")
    root = shared_data / folder
    images = sorted(p for p in (root / "images").rglob("*") if p.is_file())
    assert len(images) >= 40
    with_masks = 0
    for path in images:
        seg = (root / "segs" / path.relative_to(root / "images")).with_suffix(".png")
        result = unwrap_portrait(
            path,
            config=config,
            detector=detector,
            layout=layout,
            mask_path=seg if seg.exists() else None,
        )
        with_masks += seg.exists()
        covered = result.raster.covered
        observed = float((result.texture.visibility[covered] > 0.5).float().mean())
        assert observed > 0.3, (path, observed)
        assert result.geometry.face_width >= 64
    assert with_masks > 0
