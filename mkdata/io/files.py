"""Small file-system helpers shared by the writers."""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path


def default_file_mode() -> int:
    """The mode an ordinary ``open(path, "w")`` gives a new file under the process's umask
    (``tempfile.mkstemp`` creates 0600 files, which a dataset shared with a group cannot read)."""
    mask = os.umask(0)
    os.umask(mask)
    return 0o666 & ~mask


def _probe(folder: Path, target: Path) -> None:
    import tempfile

    from mkdata.errors import MkdataError

    try:
        fd, name = tempfile.mkstemp(prefix=".mkdata-probe-", dir=folder)
        os.close(fd)
        os.unlink(name)
    except OSError as exc:
        raise MkdataError(f"cannot write in {folder} ({exc.strerror or exc})", target) from None


def _existing_parent(path: Path) -> Path:
    probe = path
    while not probe.exists() and probe != probe.parent:
        probe = probe.parent
    return probe


def check_output_folder(path: str | Path) -> Path:
    """Fail now, in one line, if ``path`` cannot become a writable output folder: it is a file,
    a parent on the way is a file, or the nearest existing folder is not writable (read-only,
    disk full). Nothing is created."""
    from mkdata.errors import MkdataError

    path = Path(path)
    if path.exists() and not path.is_dir():
        raise MkdataError("exists and is not a folder (give a folder for the output)", path)
    parent = _existing_parent(path)
    if not parent.is_dir():
        raise MkdataError(f"cannot create a folder here: {parent} is a file", path)
    _probe(parent, path)
    return path


def check_output_file(path: str | Path) -> Path:
    """The same for an output file: not a folder, and its folder can be created and written."""
    from mkdata.errors import MkdataError

    path = Path(path)
    if path.is_dir():
        raise MkdataError("is a folder (give a file name for the output)", path)
    parent = _existing_parent(path.parent)
    if not parent.is_dir():
        raise MkdataError(f"cannot create the file: {parent} is a file", path)
    _probe(parent, path)
    return path


@contextmanager
def replacing(path: str | Path) -> Iterator[Path]:
    """Yield a temporary path beside ``path`` (``.NAME.tmp-PID``, the name a dataset's crash
    cleanup looks for) to write in the block; it is renamed over ``path`` when the block ends
    without an exception, so a reader sees the old file or the new one, and removed otherwise, so
    a failed write leaves ``path`` as it was and no debris."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def write_bytes_atomic(path: str | Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` fsynced, through :func:`replacing`."""
    with replacing(path) as tmp, open(tmp, "wb") as handle:
        handle.write(data)
        handle.flush()
        os.fsync(handle.fileno())
    return Path(path)


def write_json_atomic(path: Path, data) -> None:
    """Write ``data`` as JSON to ``path`` through a temporary file, fsynced, then one rename."""
    import json

    write_bytes_atomic(path, json.dumps(data, indent=1, default=str).encode())


#: the file :func:`mark_cases_folder` writes
CASES_MARKER = "mkdata-cases.json"
CASES_SCHEMA = "mkdata-cases-v1"


#: the ``schema`` of the JSON file that marks a folder as mkdata's own output: a dataset, the
#: folder of ``mkdata run`` / ``unwrap``, the cases of ``eval removal`` / ``train coverage``
#: (never read as portraits of a folder it sits in)
OUTPUT_MARKERS = {
    "dataset.json": "mkdata-dataset-v1",
    "geometry.json": "geometry-v1",
    CASES_MARKER: CASES_SCHEMA,
}


def mkdata_output(folder: Path) -> str | None:
    """The name of the file that marks ``folder`` as mkdata's own output (a dataset's
    ``dataset.json``, a run's ``geometry.json``, a cases folder's ``mkdata-cases.json``, with
    mkdata's schema), or None."""
    import json

    for name, schema in OUTPUT_MARKERS.items():
        marker = folder / name
        try:
            if not marker.is_file() or marker.stat().st_size > (64 << 20):
                continue
            data = json.loads(marker.read_bytes())
        except (OSError, ValueError):
            continue
        if isinstance(data, dict) and data.get("schema") == schema:
            return name
    return None


def mark_cases_folder(work: Path, about: dict) -> None:
    """Mark ``work``, a folder of an evaluation's or a training's cases (painted photos, run
    folders), as mkdata's output, so that a folder of portraits it sits in does not read its
    PNGs as portraits (:func:`mkdata_output`); ``about`` is recorded in the marker."""
    marker = Path(work) / CASES_MARKER
    if not marker.is_file():
        write_json_atomic(marker, {"schema": CASES_SCHEMA, **about})


def holds(outer: str | Path, inner: str | Path) -> bool:
    """Whether the folder ``outer`` is ``inner`` or a folder above it (paths resolved)."""
    out, inside = Path(outer).resolve(), Path(inner).resolve()
    return out == inside or out in inside.parents


def check_not_above(work: Path, folder: Path, what: str) -> None:
    """Refuse a ``work`` folder that is ``folder`` or holds it: its outputs would be read as
    ``folder``'s portraits."""
    from mkdata.errors import MkdataError

    if holds(work, folder):
        raise MkdataError(
            f"{what} would hold the folder of portraits {folder}: give one that is not that "
            "folder or a folder above it",
            work,
        )


def portrait_files(root: Path, extensions) -> list[Path]:
    """The files below ``root`` with one of ``extensions`` (lower case, with the dot), sorted,
    leaving out hidden entries and the folders of mkdata's own output (:func:`mkdata_output`);
    symlinks to folders are not followed (as ``Path.rglob`` does not), symlinks to files are."""
    found: list[Path] = []
    stack = [Path(root)]
    while stack:
        folder = stack.pop()
        try:
            entries = list(os.scandir(folder))
        except OSError:
            continue
        for entry in entries:
            if entry.name.startswith("."):
                continue
            path = Path(entry.path)
            if entry.is_dir(follow_symlinks=False):
                if mkdata_output(path) is None:
                    stack.append(path)
            elif entry.is_file() and path.suffix.lower() in extensions:
                found.append(path)
    return sorted(found)


def check_run_folder(output: str | Path, image: str | Path) -> None:
    """Refuse, before any work, an output folder that holds the results of another photo (its
    ``geometry.json`` names another image): a command writes only its own files, so ``unwrap``
    of one photo into the run folder of another left that photo's materials beside the new
    face and every later edit mixed the two."""
    import json

    from mkdata.errors import MkdataError

    marker = Path(output) / "geometry.json"
    try:
        recorded = json.loads(marker.read_bytes()).get("image")
    except (OSError, ValueError, AttributeError):
        return
    if not isinstance(recorded, str) or not Path(recorded).is_absolute():
        return  # folders written before recorded the path as given
    if Path(recorded).resolve() == Path(image).resolve():
        return
    raise MkdataError(
        f"holds the results of another photo ({recorded}): give another -o, or remove the folder",
        output,
    )
