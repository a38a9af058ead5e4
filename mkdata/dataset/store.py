"""Where a dataset lives: a local folder, or a prefix of an object store (``s3://bucket/prefix``,
``gs://...``, any filesystem fsspec knows).

A local dataset keeps the POSIX layout of :mod:`mkdata.dataset.catalog` (snapshot folders behind
a ``catalog`` symlink, ``flock``). An object store has no rename and no symlink, so a dataset
there is laid out for what object stores do guarantee, that a single PUT is atomic (a reader
sees the old object or the new one, never a mix) and that a conditional PUT (``If-None-Match:
*``) fails when the key exists::

    s3://bucket/prefix/
      dataset.json                     manifest (one PUT)
      catalog/catalog.parquet          the whole catalog, replaced by one PUT
      rows/<id>.json                   journal rows (one PUT each, after the sample's files)
      samples/<id>/<version>/...       each build of a sample under a new version
      .lock                            the build lease (created with If-None-Match: *)

``pandas.read_parquet("s3://bucket/prefix/catalog", storage_options=...)`` reads the catalog
with no mkdata installed. Workers publish a sample by uploading its files under a new version
(nothing refers to it yet), then its journal row; the driver commits the catalog from the
journal, then deletes versions no row refers to: the order of the local layout, without a
rename.

Credentials and endpoints come from the environment the filesystem reads (``AWS_ACCESS_KEY_ID``,
``AWS_SECRET_ACCESS_KEY``, ``AWS_ENDPOINT_URL`` for S3-compatible stores such as MinIO, ...), or
from ``storage_options``.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

from mkdata.errors import ConfigError, MkdataError

#: the catalog's single object under an object-store dataset
CATALOG_OBJECT = "catalog/catalog.parquet"


def is_url(location) -> bool:
    """Whether ``location`` names an object store (``scheme://...``, not ``file://``)."""
    text = str(location)
    return "://" in text and not text.startswith("file://")


def storage_options_from_env() -> dict:
    """fsspec options for S3-compatible stores from the environment: ``AWS_ENDPOINT_URL`` (the
    variable boto3 also reads) as the endpoint."""
    endpoint = os.environ.get("AWS_ENDPOINT_URL") or os.environ.get("MKDATA_S3_ENDPOINT")
    return {"client_kwargs": {"endpoint_url": endpoint}} if endpoint else {}


class ObjectStore:
    """A dataset root on an fsspec filesystem.

    Args:
        url: ``scheme://bucket/prefix``.
        storage_options: passed to fsspec (default: :func:`storage_options_from_env` for S3).
    """

    def __init__(self, url: str, storage_options: dict | None = None) -> None:
        try:
            import fsspec
        except ImportError as exc:  # pragma: no cover - fsspec comes with the cloud extra
            raise ConfigError(
                "datasets on object stores need fsspec and its filesystem "
                "(pip install 'mkdata[cloud]')",
                url,
            ) from exc
        self.url = str(url).rstrip("/")
        scheme = self.url.split("://", 1)[0]
        if storage_options is None:
            storage_options = storage_options_from_env() if scheme in ("s3", "s3a") else {}
        self.storage_options = storage_options
        try:
            self.fs, self.root = fsspec.core.url_to_fs(self.url, **storage_options)
        except (ImportError, ValueError) as exc:
            raise ConfigError(f"cannot open this store ({exc})", url) from None
        self.root = self.root.rstrip("/")

    def __reduce__(self):  # workers open their own connection
        return ObjectStore, (self.url, self.storage_options)

    def key(self, rel: str) -> str:
        return f"{self.root}/{rel}" if rel else self.root

    def url_of(self, rel: str) -> str:
        return f"{self.url}/{rel}"

    def _error(self, exc: Exception, rel: str, doing: str) -> MkdataError:
        return MkdataError(f"cannot {doing} ({type(exc).__name__}: {exc})", self.url_of(rel))

    def put_bytes(self, rel: str, data: bytes) -> None:
        """Write one object (atomic for readers)."""
        try:
            self.fs.pipe_file(self.key(rel), data)
        except OSError as exc:
            raise self._error(exc, rel, "write") from None

    def put_json(self, rel: str, data) -> None:
        self.put_bytes(rel, json.dumps(data, indent=1, default=str).encode())

    def create_exclusive(self, rel: str, data: bytes) -> bool:
        """Create ``rel`` only if it does not exist (a conditional PUT); False if it did."""
        try:
            self.fs.pipe_file(self.key(rel), data, mode="create")
            return True
        except FileExistsError:
            return False
        except TypeError:  # a filesystem without conditional writes: check, then write
            if self.exists(rel):
                return False
            self.put_bytes(rel, data)
            return True
        except OSError as exc:
            if "PreconditionFailed" in str(exc) or "412" in str(exc):
                return False
            raise self._error(exc, rel, "create") from None

    def get_bytes(self, rel: str) -> bytes:
        try:
            return self.fs.cat_file(self.key(rel))
        except FileNotFoundError:
            raise
        except OSError as exc:
            raise self._error(exc, rel, "read") from None

    def get_json(self, rel: str):
        return json.loads(self.get_bytes(rel))

    def exists(self, rel: str) -> bool:
        try:
            return self.fs.exists(self.key(rel))
        except OSError as exc:
            raise self._error(exc, rel, "reach") from None

    def size(self, rel: str) -> int | None:
        try:
            return int(self.fs.info(self.key(rel))["size"])
        except FileNotFoundError:
            return None

    def list_objects(self, prefix: str = "") -> dict[str, dict]:
        """``{path relative to the root: the filesystem's info}`` of every object under
        ``prefix`` (the whole root by default)."""
        base = self.key(prefix).rstrip("/")
        try:
            found = self.fs.find(base, detail=True)
        except FileNotFoundError:
            return {}
        except OSError as exc:
            raise self._error(exc, prefix, "list") from None
        cut = len(self.root) + 1
        return {path[cut:]: info for path, info in found.items() if info.get("type") != "directory"}

    def list_files(self, prefix: str) -> dict[str, int]:
        """``{path relative to the root: size}`` of every object under ``prefix``."""
        return {rel: int(info.get("size", 0)) for rel, info in self.list_objects(prefix).items()}

    def delete(self, rel: str) -> None:
        try:
            self.fs.rm_file(self.key(rel))
        except FileNotFoundError:
            pass

    def delete_prefix(self, prefix: str) -> None:
        files = [self.key(rel) for rel in self.list_files(prefix)]
        if files:
            self.fs.rm(files)
        self.fs.invalidate_cache()

    def upload_folder(self, local: Path, prefix: str) -> dict[str, int]:
        """Upload every file below ``local`` to ``prefix/...``; returns ``{rel: size}``."""
        sizes = {}
        for path in sorted(p for p in Path(local).rglob("*") if p.is_file()):
            rel = f"{prefix}/{path.relative_to(local).as_posix()}"
            try:
                self.fs.put_file(str(path), self.key(rel))
            except OSError as exc:
                raise self._error(exc, rel, "upload") from None
            sizes[rel] = path.stat().st_size
        return sizes

    def download(self, rel: str, local: Path) -> Path:
        local = Path(local)
        local.parent.mkdir(parents=True, exist_ok=True)
        try:
            self.fs.get_file(self.key(rel), str(local))
        except FileNotFoundError:
            raise MkdataError("is missing", self.url_of(rel)) from None
        except OSError as exc:
            raise self._error(exc, rel, "download") from None
        return local


def open_store(location, storage_options: dict | None = None) -> ObjectStore | None:
    """The :class:`ObjectStore` of a URL; None for a local path."""
    return ObjectStore(str(location), storage_options) if is_url(location) else None


# ------------------------------------------------------------------ what a build worker writes


class LocalDataset:
    """A build worker's view of a dataset folder: stage under the sample's folder, publish by
    one ``rename``, journal rows replaced atomically."""

    remote = False

    def __init__(self, root) -> None:
        self.root = Path(root)

    def staging(self, sample_id: str, version: str) -> Path:
        return self.root / "samples" / sample_id / f".tmp-{version}"

    def publish(self, staging: Path, sample_id: str, version: str) -> str:
        os.replace(staging, self.root / "samples" / sample_id / version)
        return f"samples/{sample_id}/{version}"

    def write_row(self, row: dict) -> None:
        from mkdata.io.files import write_json_atomic

        write_json_atomic(self.root / "rows" / f"{row['id']}.json", row)

    def fetch(self, rel: str, scratch: Path) -> Path:
        """A local path of the dataset's file ``rel``."""
        return self.root / rel

    def discard(self, staging: Path) -> None:
        import shutil

        shutil.rmtree(staging, ignore_errors=True)


class RemoteDataset:
    """A build worker's view of a dataset on an object store: stage in a local temporary folder,
    publish by uploading it under the new version, then the journal row (one PUT)."""

    remote = True

    def __init__(self, store: ObjectStore) -> None:
        self.store = store

    def staging(self, sample_id: str, version: str) -> Path:
        import tempfile

        return Path(tempfile.mkdtemp(prefix=f"mkdata-{sample_id}-")) / version

    def publish(self, staging: Path, sample_id: str, version: str) -> str:
        rel = f"samples/{sample_id}/{version}"
        self.store.upload_folder(staging, rel)
        return rel

    def write_row(self, row: dict) -> None:
        self.store.put_json(f"rows/{row['id']}.json", row)

    def fetch(self, rel: str, scratch: Path) -> Path:
        return self.store.download(rel, Path(scratch) / rel)

    def discard(self, staging: Path) -> None:
        import shutil

        shutil.rmtree(Path(staging).parent, ignore_errors=True)  # the temporary folder


def dataset_io(location):
    """:class:`RemoteDataset` for a URL, :class:`LocalDataset` for a folder."""
    store = open_store(location)
    return RemoteDataset(store) if store is not None else LocalDataset(location)


def read_dataset_file(location, rel: str) -> bytes | None:
    """The bytes of the file ``rel`` of a dataset folder or URL; None when it is missing."""
    store = open_store(location)
    if store is None:
        path = Path(location) / rel
        return path.read_bytes() if path.is_file() else None
    try:
        return store.get_bytes(rel)
    except FileNotFoundError:
        return None
