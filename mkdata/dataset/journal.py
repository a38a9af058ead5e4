"""The dataset's journal and lock: one JSON row per built sample (``rows/<id>.json``) with the
size and sha256 of every file it published, the ``flock`` that keeps a second build out, and the
clean-up of what a killed build left (see :mod:`mkdata.dataset.build` for the order of writes)."""

from __future__ import annotations

import datetime as _dt
import fcntl
import json
import os
import shutil
import socket
from pathlib import Path

from mkdata.dataset.bare_subspaces import MODELS_DIR
from mkdata.dataset.catalog import parse_manifest
from mkdata.dataset.ingest import sha256_file
from mkdata.errors import MkdataError

#: keys of a journal row that are not catalog columns: the files' sizes and hashes, and whether a
#: failure was the input's or the machine's
JOURNAL_ONLY = ("files", "failure")


class DatasetLockedError(MkdataError):
    """Another build holds the dataset."""


class DatasetMismatchError(MkdataError):
    """The dataset was built from another source or in another UV space."""


def now_utc() -> str:
    return _dt.datetime.now(_dt.timezone.utc).isoformat()


def write_journal_row(dataset, row: dict) -> None:
    """Write a sample's journal row into ``dataset`` (a folder, a URL or a worker's dataset view
    of :mod:`mkdata.dataset.store`); a full disk loses the row (the driver still gets it, and the
    next build retries the sample), never the build."""
    from mkdata.dataset.store import dataset_io

    io = dataset if hasattr(dataset, "write_row") else dataset_io(dataset)
    try:
        io.write_row(row)
    except (OSError, MkdataError) as error:
        error = getattr(error, "__cause__", None) or error
        if row.get("status") == "ok":
            row.update(
                status="failed",
                error=f"cannot write the journal row ({getattr(error, 'strerror', None) or error})",
                failure="environment",
            )


def staged_records(folder: Path, rel: str) -> dict:
    """``{rel/file: [size, sha256]}`` of every file below ``folder``, a version staged or published
    as ``rel`` of its dataset (what the journal keeps)."""
    return {
        f"{rel}/{path.relative_to(folder).as_posix()}": [path.stat().st_size, sha256_file(path)]
        for path in sorted(p for p in Path(folder).rglob("*") if p.is_file())
    }


def file_records(dataset: Path, folder: Path) -> dict:
    """``{path relative to the dataset: [size, sha256]}`` of every file of a published version."""
    return staged_records(folder, Path(folder).relative_to(dataset).as_posix())


def check_records(records: dict, size_of, sha256_of=None) -> str | None:
    """Why files differ from their journal ``records`` (None: they do not): ``size_of(rel)`` is
    the size now (None: missing); with ``sha256_of(rel)`` the hashes are compared too."""
    for rel, (size, sha) in records.items():
        actual = size_of(rel)
        if actual is None:
            return f"{rel} is missing"
        if actual != size:
            return f"{rel} is {actual} bytes, the journal recorded {size}"
        if sha256_of is not None and sha256_of(rel) != sha:
            return f"{rel} does not match its recorded sha256"
    return None


def verify_row(dataset: Path, row: dict, *, hashes: bool = False) -> str | None:
    """Why the files of an ok row do not match what its journal recorded (None: they do). Sizes
    always; sha256 too with ``hashes``. Rows written before records existed check existence."""
    records = row.get("files")
    if not records:
        return (
            None if (dataset / str(row.get("exr_path"))).is_file() else "materials.exr is missing"
        )

    def size_of(rel: str) -> int | None:
        try:
            return (dataset / rel).stat().st_size
        except OSError:
            return None

    return check_records(
        records, size_of, (lambda rel: sha256_file(dataset / rel)) if hashes else None
    )


def read_journal(dataset: Path, *, verify: bool = False) -> dict[str, dict]:
    """Rows of ``rows/*.json`` whose files are whole: an ok row whose files are missing or differ
    in size from the journal's record (in sha256 too with ``verify``) is dropped, so the sample is
    built again."""
    rows = {}
    folder = dataset / "rows"
    if not folder.is_dir():
        return rows
    for path in sorted(folder.glob("*.json")):
        try:
            row = json.loads(path.read_text())
        except (OSError, ValueError):
            path.unlink(missing_ok=True)
            continue
        if row.get("status") == "ok" and verify_row(dataset, row, hashes=verify) is not None:
            path.unlink(missing_ok=True)
            continue
        rows[row["id"]] = row
    return rows


class DatasetLock:
    """An exclusive, non-blocking ``flock`` on ``DATASET/.lock``."""

    def __init__(self, dataset: Path) -> None:
        self.path = dataset / ".lock"
        self.handle = None

    def __enter__(self) -> "DatasetLock":
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            handle = open(self.path, "a+")
        except OSError as exc:
            raise MkdataError(
                f"cannot create the dataset lock ({exc.strerror or exc})", self.path
            ) from None
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            handle.seek(0)
            holder = handle.read().strip() or "unknown"
            handle.close()
            raise DatasetLockedError(
                f"another mkdata build is running on this dataset ({holder}); wait for it or stop "
                "it",
                self.path.parent,
            ) from None
        try:
            handle.seek(0)
            handle.truncate()
            handle.write(f"pid {os.getpid()} on {socket.gethostname()} since {now_utc()}\n")
            handle.flush()
        except OSError as exc:
            fcntl.flock(handle, fcntl.LOCK_UN)
            handle.close()
            raise MkdataError(
                f"cannot write the dataset lock ({exc.strerror or exc}); nothing was changed",
                self.path,
            ) from None
        self.handle = handle
        return self

    def __exit__(self, *exc) -> None:
        if self.handle is not None:
            self.handle.truncate(0)
            fcntl.flock(self.handle, fcntl.LOCK_UN)
            self.handle.close()


def clean_leftovers(dataset: Path) -> None:
    """Remove what a killed build left half-written (only called under the lock)."""
    for staging in (dataset / "samples").glob("*/.tmp-*"):
        shutil.rmtree(staging, ignore_errors=True)
    for tmp in list((dataset / "rows").glob(".*.tmp-*")) + list(dataset.glob(".*.tmp-*")):
        tmp.unlink(missing_ok=True)
    for link in dataset.glob(".catalog-link-*"):
        link.unlink(missing_ok=True)
    for tmp in (dataset / MODELS_DIR).glob(".*.tmp*"):
        tmp.unlink(missing_ok=True)


def collect_garbage(dataset: Path, rows: dict[str, dict]) -> None:
    """Delete sample versions that no committed row refers to."""
    keep = {str(Path(r["exr_path"]).parent) for r in rows.values() if r.get("exr_path")}
    samples = dataset / "samples"
    if not samples.is_dir():
        return
    for sample_dir in samples.iterdir():
        for version in sample_dir.iterdir():
            if not version.name.startswith(".") and str(version.relative_to(dataset)) not in keep:
                shutil.rmtree(version, ignore_errors=True)
        if not any(sample_dir.iterdir()):
            sample_dir.rmdir()


def read_manifest(dataset: Path) -> dict | None:
    path = dataset / "dataset.json"
    if not path.is_file():
        return None
    return parse_manifest(path.read_bytes(), path)
