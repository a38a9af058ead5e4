"""Sources on object stores: ``mkdata build s3://bucket/portraits -o DATASET``.

A build reads its source twice: the driver scans it (layout, labels, splits, the sha256 of every
image, the label order of the masks), and each worker reads the image and mask of its sample.
With a source on an object store the driver keeps a **mirror** of it in a local cache folder
(:func:`mirror_source`: downloaded once, then only what changed, by size and ETag) and scans that,
so the dataset's ids, hashes and ``source_path`` are exactly those of the same files in a folder.
A worker on the driver's machine reads the mirror; one on another node, where the mirror's path
does not exist, fetches its sample's files from the store into its own cache
(:func:`fetch_sample_file`) and checks the image's sha256 against the one the driver scanned, so a
file replaced on the store in the middle of a build fails that sample instead of entering the
dataset under the old hash.

Object keys are names chosen by whoever filled the bucket: a key that is not a plain relative path
(``..``, an absolute path, a backslash, an empty part) is refused before anything is downloaded.

The cache folder: ``--source-cache`` / ``source_cache=``, else ``$MKDATA_CACHE/sources``, else
``~/.cache/mkdata/sources``; one sub-folder per source URL.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

from mkdata.dataset.store import ObjectStore
from mkdata.errors import ConfigError, MkdataError

MIRROR_MANIFEST = ".mkdata-mirror.json"


def default_cache() -> Path:
    root = os.environ.get("MKDATA_CACHE")
    return (Path(root) if root else Path.home() / ".cache" / "mkdata") / "sources"


def mirror_folder(url: str, cache: str | Path | None = None) -> Path:
    """Where the mirror of ``url`` lives (it need not exist yet): a sub-folder of the cache named
    by a digest of the URL, so that two sources never share one mirror (each mirror deletes the
    files its source no longer holds)."""
    digest = hashlib.sha256(str(url).rstrip("/").encode()).hexdigest()[:16]
    return (Path(cache) if cache is not None else default_cache()) / digest


def safe_relative(key: str, url: str) -> str:
    """``key`` as a relative POSIX path, or a one-line error for a key that would leave the
    mirror (``..``, absolute, backslashes, empty parts)."""
    if key.startswith("/") or "\\" in key or any(p in ("", ".", "..") for p in key.split("/")):
        raise ConfigError(
            f"the source holds an object whose name is not a plain path: {key!r}", url
        )
    return key


def _listing(store: ObjectStore) -> dict[str, dict]:
    """``{relative path: {"size", "etag"}}`` of every object under the store's root, each name
    checked by :func:`safe_relative`."""
    return {
        safe_relative(rel, store.url): {
            "size": int(info.get("size", 0)),
            "etag": str(info.get("ETag") or info.get("etag") or info.get("mtime") or ""),
        }
        for rel, info in store.list_objects().items()
    }


def mirror_source(
    url: str,
    cache: str | Path | None = None,
    *,
    storage_options: dict | None = None,
    progress=None,
) -> Path:
    """Bring the local mirror of the source ``url`` up to date and return its folder.

    Objects whose size and ETag match the mirror's record are not downloaded again; objects gone
    from the store are removed from the mirror. ``progress(done, total)`` is called per file.

    Raises:
        ConfigError: an object name that is not a plain relative path, or an empty source.
        MkdataError: the store cannot be listed or read.
    """
    store = ObjectStore(url, storage_options)
    listing = _listing(store)
    if not listing:
        raise ConfigError("the source holds no files", url)
    folder = mirror_folder(url, cache)
    folder.mkdir(parents=True, exist_ok=True)
    record_path = folder / MIRROR_MANIFEST
    try:
        record = json.loads(record_path.read_text()).get("files", {})
    except (OSError, ValueError, AttributeError):
        record = {}
    for n, (rel, info) in enumerate(sorted(listing.items())):
        local = folder / rel
        if record.get(rel) != info or not local.is_file() or local.stat().st_size != info["size"]:
            partial = local.with_name(f".{local.name}.{os.getpid()}.part")  # two builds at once
            store.download(rel, partial)
            partial.replace(local)
            record[rel] = info
        if progress is not None:
            progress(n + 1, len(listing))
    for rel in sorted(set(record) - set(listing)):
        (folder / rel).unlink(missing_ok=True)
        record.pop(rel)
    tmp = record_path.with_name(f".{record_path.name}.tmp")
    tmp.write_text(json.dumps({"url": str(url), "files": record}, indent=0))
    tmp.replace(record_path)
    return folder


def fetch_sample_file(
    url: str,
    rel: str,
    *,
    sha256: str | None = None,
    cache: str | Path | None = None,
    storage_options: dict | None = None,
) -> Path:
    """One file of the source ``url`` in this node's mirror, downloaded when missing; with
    ``sha256``, checked against it (a file changed on the store since the scan is an input error
    naming it)."""
    from mkdata.dataset.ingest import sha256_file

    rel = safe_relative(rel, url)
    local = mirror_folder(url, cache) / rel
    matches = local.is_file() and (sha256 is None or sha256_file(local) == sha256)
    if not matches:
        partial = local.with_name(f".{local.name}.{os.getpid()}.part")
        ObjectStore(url, storage_options).download(rel, partial)
        partial.replace(local)
        matches = sha256 is None or sha256_file(local) == sha256
    if not matches:
        raise MkdataError(
            "changed on the store since the build scanned it (rerun the build)",
            f"{str(url).rstrip('/')}/{rel}",
        )
    return local


def locate(
    folder: str | Path,
    rel: str,
    *,
    url: str | None = None,
    sha256: str | None = None,
    cache: str | Path | None = None,
) -> Path:
    """A file of a build's source: ``folder / rel`` (the source folder, or the driver's mirror of
    a source on an object store) when this node sees it, else fetched from ``url`` into this
    node's mirror and checked against ``sha256`` (:func:`fetch_sample_file`)."""
    local = Path(folder) / rel
    if local.is_file() or not url:
        return local
    return fetch_sample_file(url, rel, sha256=sha256, cache=cache)
