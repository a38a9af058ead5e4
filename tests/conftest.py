"""Shared fixtures: the public-domain portraits, the shared research data, devices."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
import torch

REPO = Path(__file__).resolve().parents[1]
SHARED_DATA = Path(os.environ.get("MKDATA_SHARED_DATA", REPO.parent / "shared" / "data"))


def public_domain_portraits() -> dict[str, Path]:
    """The two real portraits our dependencies ship (public domain)."""
    import matplotlib.cbook
    import skimage.data

    return {
        "grace_hopper": Path(matplotlib.cbook.get_sample_data("grace_hopper.jpg", asfileobj=False)),
        "astronaut": Path(skimage.data.__file__).parent / "astronaut.png",
    }


@pytest.fixture(scope="session")
def portraits() -> dict[str, Path]:
    return public_domain_portraits()


@pytest.fixture(scope="session")
def shared_data() -> Path:
    if not SHARED_DATA.is_dir():
        pytest.skip(
            f"shared research data not found at {SHARED_DATA} (fresh clone without ../shared)"
        )
    return SHARED_DATA


@pytest.fixture(scope="session")
def layout():
    from mkdata.uv.layout import load_layout

    return load_layout()


@pytest.fixture(scope="session")
def detector(layout):
    from mkdata.geometry.mediapipe_backend import MediaPipeFaceMesh

    det = MediaPipeFaceMesh(canonical_vertices=layout.vertices, triangles=layout.triangles)
    yield det
    det.close()


@pytest.fixture(scope="session")
def hopper(portraits, detector):
    """(LoadedImage, FaceGeometry) of grace_hopper.jpg."""
    from mkdata.io.images import load_image

    image = load_image(portraits["grace_hopper"])
    return image, detector.detect(image.srgb8, source="grace_hopper")


DEVICES = ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])


@pytest.fixture(params=DEVICES)
def device(request) -> str:
    return request.param


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(1234)
