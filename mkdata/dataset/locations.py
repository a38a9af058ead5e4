"""The build driver's dataset, on disk or on an object store: one interface over
:mod:`mkdata.dataset.journal` and :mod:`mkdata.dataset.catalog` (a folder) and
:mod:`mkdata.dataset.remote` (a URL), so that :func:`mkdata.dataset.build.build_dataset` runs the
same steps in the same order on both."""

from __future__ import annotations

import shutil
import tempfile
from pathlib import Path

from mkdata.dataset import bare_subspaces, journal, remote
from mkdata.dataset.catalog import commit_catalog, write_json_atomic
from mkdata.dataset.store import ObjectStore, open_store
from mkdata.errors import ConfigError


class LocalLocation:
    """A dataset folder (the POSIX layout of :mod:`mkdata.dataset.catalog`)."""

    remote = False

    def __init__(self, path) -> None:
        self.path = Path(path)
        self.location = str(self.path.resolve())
        self.models_root = self.path
        self.existed = self.path.exists()

    def __str__(self) -> str:
        return str(self.path)

    def check_writable(self) -> None:
        path = self.path
        if path.exists() and not path.is_dir():
            raise ConfigError("dataset path exists and is not a folder", path)
        if (
            path.is_dir()
            and any(path.iterdir())
            and not (path / "dataset.json").exists()
            and not (path / ".lock").exists()
        ):
            raise journal.DatasetMismatchError(
                "folder is not empty and is not an mkdata dataset: refusing to write into it", path
            )

    def lock(self):
        return journal.DatasetLock(self.path)

    def renew(self) -> None:
        pass

    def read_manifest(self) -> dict | None:
        return journal.read_manifest(self.path)

    def prepare(self) -> None:
        journal.clean_leftovers(self.path)
        (self.path / "rows").mkdir(exist_ok=True)
        (self.path / "samples").mkdir(exist_ok=True)

    def read_journal(self, *, verify: bool = False, ids=None) -> dict[str, dict]:
        rows = journal.read_journal(self.path, verify=verify)
        return rows if ids is None else {k: v for k, v in rows.items() if k in ids}

    def commit_catalog(self, rows: list[dict]) -> None:
        commit_catalog(self.path, rows)

    def write_manifest(self, manifest: dict) -> None:
        write_json_atomic(self.path / "dataset.json", manifest)

    def collect_garbage(self, rows: dict[str, dict]) -> None:
        journal.collect_garbage(self.path, rows)

    def model_spec_root(self) -> str:
        return str(self.path)

    def models_ready(self) -> None:
        pass

    def publish_models(self, files) -> None:
        pass

    def remove_unused_models(self, keep) -> None:
        bare_subspaces.remove_unused_models(self.path, keep)

    def close(self) -> None:
        """After the lock is released: a folder this build made and left holding only its
        lock file (it stopped before the first write) is removed again."""
        if self.existed or not self.path.is_dir():
            return
        if [p.name for p in self.path.iterdir()] == [".lock"]:
            (self.path / ".lock").unlink(missing_ok=True)
            self.path.rmdir()


class StoreLocation:
    """A dataset on an object store (the layout of :mod:`mkdata.dataset.store`). The driver
    keeps the bare-skin subspaces it fits in a local folder and uploads them; the workers
    download the one their task names."""

    remote = True

    def __init__(self, store: ObjectStore) -> None:
        self.store = store
        self.location = store.url
        self._lease = None
        self.models_root = Path(tempfile.mkdtemp(prefix="mkdata-models-"))

    def __str__(self) -> str:
        return self.store.url

    def check_writable(self) -> None:
        if not self.store.exists("dataset.json") and not self.store.exists(remote.LOCK_OBJECT):
            if self.store.list_files(""):
                raise journal.DatasetMismatchError(
                    "prefix is not empty and is not an mkdata dataset: refusing to write into it",
                    self.store.url,
                )

    def lock(self):
        self._lease = remote.StoreLease(self.store)
        return self._lease

    def renew(self) -> None:
        if self._lease is not None:
            self._lease.renew()

    def read_manifest(self) -> dict | None:
        return remote.read_manifest_store(self.store)

    def prepare(self) -> None:
        pass  # nothing is staged on the store: uploads without a row are collected as garbage

    def read_journal(self, *, verify: bool = False, ids=None) -> dict[str, dict]:
        return remote.read_journal_store(self.store, verify=verify, ids=ids)

    def commit_catalog(self, rows: list[dict]) -> None:
        remote.commit_catalog_store(self.store, rows)
        self.renew()

    def write_manifest(self, manifest: dict) -> None:
        self.store.put_json("dataset.json", manifest)

    def collect_garbage(self, rows: dict[str, dict]) -> None:
        remote.collect_garbage_store(self.store, rows)

    def model_spec_root(self) -> str:
        return self.store.url

    def models_ready(self) -> None:
        remote.download_models(self.store, self.models_root)

    def publish_models(self, files) -> None:
        remote.upload_models(self.store, self.models_root, files)

    def remove_unused_models(self, keep) -> None:
        remote.remove_unused_models_store(self.store, keep)

    def close(self) -> None:
        shutil.rmtree(self.models_root, ignore_errors=True)


def dataset_location(dataset) -> LocalLocation | StoreLocation:
    store = open_store(dataset)
    return StoreLocation(store) if store is not None else LocalLocation(dataset)
