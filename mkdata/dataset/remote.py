"""The build driver's side of a dataset on an object store (layout: :mod:`mkdata.dataset.store`):
the lease that keeps a second build out, the journal, the catalog commit, the manifest and the
clean-up. Each is the object-store counterpart of a function of :mod:`mkdata.dataset.journal` or
:mod:`mkdata.dataset.catalog`."""

from __future__ import annotations

import hashlib
import io
import json
import os
import socket
import time
from pathlib import Path

import pyarrow.parquet as pq

from mkdata.dataset.catalog import parse_manifest, rows_to_table
from mkdata.dataset.journal import DatasetLockedError, check_records, now_utc
from mkdata.dataset.store import CATALOG_OBJECT, ObjectStore
from mkdata.errors import MkdataError

LOCK_OBJECT = ".lock"
#: a lease not renewed for this long belongs to a build that died (a build renews it at every
#: catalog commit, every ``commit_every_s``)
LEASE_S = 600.0


class StoreLease:
    """The object-store lock of a dataset: ``.lock`` created with a conditional PUT
    (``If-None-Match: *``), renewed at every commit, deleted at the end. A lease older than
    :data:`LEASE_S` is taken over (its holder died without deleting it)."""

    def __init__(self, store: ObjectStore, lease_s: float = LEASE_S) -> None:
        self.store = store
        self.lease_s = lease_s
        self.token = f"pid {os.getpid()} on {socket.gethostname()} since {now_utc()}"
        self.held = False

    def _body(self) -> bytes:
        return json.dumps({"holder": self.token, "renewed": time.time()}).encode()

    def __enter__(self) -> StoreLease:
        for _ in range(2):
            if self.store.create_exclusive(LOCK_OBJECT, self._body()):
                self.held = True
                return self
            try:
                lease = self.store.get_json(LOCK_OBJECT)
            except (FileNotFoundError, ValueError):
                continue  # released (or half-visible) in between: try again
            if time.time() - float(lease.get("renewed", 0)) < self.lease_s:
                raise DatasetLockedError(
                    f"another mkdata build holds this dataset ({lease.get('holder', 'unknown')}); "
                    "wait for it or stop it",
                    self.store.url,
                )
            self.store.delete(LOCK_OBJECT)  # a dead build's lease
        raise DatasetLockedError("could not take the dataset's lease", self.store.url)

    def renew(self) -> None:
        if self.held:
            self.store.put_bytes(LOCK_OBJECT, self._body())

    def __exit__(self, *exc) -> None:
        if self.held:
            try:
                lease = self.store.get_json(LOCK_OBJECT)
                if lease.get("holder") == self.token:
                    self.store.delete(LOCK_OBJECT)
            except (FileNotFoundError, ValueError, MkdataError):
                pass
            self.held = False


def read_manifest_store(store: ObjectStore) -> dict | None:
    try:
        data = store.get_bytes("dataset.json")
    except FileNotFoundError:
        return None
    return parse_manifest(data, store.url_of("dataset.json"))


def verify_row_store(
    store: ObjectStore, row: dict, sizes: dict[str, int], *, hashes: bool = False
) -> str | None:
    """:func:`mkdata.dataset.journal.verify_row` against the store's listing ``sizes``."""
    sha256_of = (lambda rel: hashlib.sha256(store.get_bytes(rel)).hexdigest()) if hashes else None
    return check_records(row.get("files") or {}, sizes.get, sha256_of)


def read_journal_store(store: ObjectStore, *, verify: bool = False, ids=None) -> dict[str, dict]:
    """The journal rows whose files are whole (see :func:`mkdata.dataset.journal.read_journal`);
    one listing of ``samples/`` checks every row's sizes. ``ids``: read only those rows (the driver
    re-reads the rows of the samples it built, not the whole journal)."""
    sizes = store.list_files("samples")
    wanted = [
        rel
        for rel in sorted(store.list_files("rows"))
        if rel.endswith(".json") and (ids is None or rel[len("rows/") : -len(".json")] in ids)
    ]
    # one request for all of them: fsspec fetches the objects concurrently
    fetched = store.fs.cat([store.key(rel) for rel in wanted], on_error="return") if wanted else {}
    rows = {}
    for rel in wanted:
        data = fetched.get(store.key(rel))
        try:
            if isinstance(data, BaseException) or data is None:
                raise FileNotFoundError(rel)
            row = json.loads(data)
        except (ValueError, FileNotFoundError):
            store.delete(rel)
            continue
        if (
            row.get("status") == "ok"
            and verify_row_store(store, row, sizes, hashes=verify) is not None
        ):
            store.delete(rel)
            continue
        rows[row["id"]] = row
    return rows


def commit_catalog_store(store: ObjectStore, rows: list[dict]) -> str:
    """The whole catalog as one Parquet object, replaced by one PUT (a reader sees the previous
    catalog or this one). Returns its URL."""
    table = rows_to_table(sorted(rows, key=lambda r: r["id"]))
    buffer = io.BytesIO()
    pq.write_table(table, buffer)
    store.put_bytes(CATALOG_OBJECT, buffer.getvalue())
    return store.url_of(CATALOG_OBJECT)


def collect_garbage_store(store: ObjectStore, rows: dict[str, dict]) -> None:
    """Delete the sample versions no committed row refers to (uploads of builds that died before
    their row, and versions a rebuild replaced)."""
    keep = {str(Path(r["exr_path"]).parent.as_posix()) for r in rows.values() if r.get("exr_path")}
    stale = []
    for rel in store.list_files("samples"):
        parts = rel.split("/")
        if len(parts) >= 3 and "/".join(parts[:3]) not in keep:
            stale.append(rel)
    for rel in stale:
        store.delete(rel)


def download_models(store: ObjectStore, folder: Path) -> None:
    """The dataset's ``models/`` (the bare-skin subspaces) into a local folder, for the driver's
    plan (small files: one PCA each)."""
    for rel, size in store.list_files("models").items():
        local = folder / rel
        if not (local.is_file() and local.stat().st_size == size):
            store.download(rel, local)


def upload_models(store: ObjectStore, folder: Path, files) -> None:
    for rel in files:
        if store.size(rel) != (folder / rel).stat().st_size:
            store.fs.put_file(str(folder / rel), store.key(rel))


def remove_unused_models_store(store: ObjectStore, keep) -> None:
    keep = {str(k) for k in keep}
    for rel in store.list_files("models"):
        if rel.startswith("models/bare-") and rel not in keep:
            store.delete(rel)
