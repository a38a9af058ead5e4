"""What a dataset records of how it was built: the mkdata commit, the dependencies' versions, the
extractor's identity and the build hash a sample's decomposition depends on."""

from __future__ import annotations

import hashlib
import json
import platform
import subprocess
from pathlib import Path

from mkdata.dataset.bare_subspaces import DATASET_SPEC
from mkdata.dataset.catalog import CATALOG_SCHEMA_FILE
from mkdata.errors import ConfigError


def git_commit() -> str | None:
    """The commit of the mkdata checkout this runs from (``+dirty`` with local changes), or None."""
    root = Path(__file__).resolve().parents[2]
    if not (root / ".git").exists():
        return None
    try:
        head = subprocess.run(
            ["git", "-C", str(root), "rev-parse", "HEAD"],
            capture_output=True,
            text=True,
            timeout=10,
        )
        if head.returncode != 0:
            return None
        dirty = subprocess.run(
            ["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
            capture_output=True,
            text=True,
            timeout=10,
        )
        return head.stdout.strip() + ("+dirty" if dirty.stdout.strip() else "")
    except (OSError, subprocess.SubprocessError):
        return None


def dependency_versions() -> dict:
    from importlib.metadata import PackageNotFoundError, version

    out = {"python": platform.python_version()}
    for name in ("torch", "numpy", "mediapipe", "OpenImageIO", "pandas", "pyarrow", "scikit-learn"):
        try:
            out[name] = version(name)
        except PackageNotFoundError:
            out[name] = None
    return out


def extractor_identity(spec: str) -> str:
    """What the build records of an extractor: ``prior``, or a file's name and content hash
    (``prior:NAME:HASH`` for a bare-skin model, ``NAME:HASH`` for a checkpoint); ``prior:dataset``
    (the dataset's own subspaces) stays as it is, its rows record which subspace they got."""
    if spec in ("prior", DATASET_SPEC):
        return spec
    prefix, file = (
        ("prior:", spec.removeprefix("prior:")) if spec.startswith("prior:") else ("", spec)
    )
    path = Path(file)
    if not path.is_file():
        raise ConfigError(
            "no such bare-skin model" if prefix else "no such extractor checkpoint", path
        )
    digest = hashlib.sha256(path.read_bytes()).hexdigest()[:16]
    return f"{prefix}{path.name}:{digest}"


def build_hash(config, uv_layout: str) -> str:
    """What a sample's decomposition depends on besides its input: the resolved config, the UV
    layout and the versions of the file schemas. The extractor is not in it: a sample whose
    extractor changed is only re-extracted (:func:`reextract_sample`), not decomposed again."""
    payload = json.dumps(
        {
            "config": config.hashed(),
            "uv_layout": uv_layout,
            "stage": "decomposition",
            "exr": "exr-v1",
            "catalog": CATALOG_SCHEMA_FILE,
        },
        sort_keys=True,
        default=str,
    )
    return hashlib.sha256(payload.encode()).hexdigest()[:16]
