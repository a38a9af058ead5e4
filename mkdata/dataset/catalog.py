"""The dataset catalog: Parquet rows with provenance (schema ``schemas/catalog-v1.json``).

On disk::

    DATASET/
      dataset.json              manifest: source, recipe, preset, counts, problems
      catalog -> .catalog/v000007   the current snapshot (a symlink, swapped atomically)
      .catalog/v000007/label=makeup/split=all/part-0.parquet
      rows/<id>.json            journal: one row per built sample, written after its files
      samples/<id>/<version>/   materials.exr and thumbs/*.png of one build of a sample

Readers see whole snapshots only: a snapshot is written completely under a new name, then the
``catalog`` symlink is replaced in one ``rename``. ``pandas.read_parquet(DATASET + "/catalog")``
reads it with no mkdata installed.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from mkdata.errors import SchemaError
from mkdata.io.files import write_json_atomic  # noqa: F401 (the dataset modules import it from here)
from mkdata.resources import load_schema

CATALOG_SCHEMA_FILE = "catalog-v1.json"
_TYPES = {
    "string": pa.string(),
    "int64": pa.int64(),
    "float64": pa.float64(),
    "bool": pa.bool_(),
    "timestamp": pa.timestamp("us", tz="UTC"),
    "list<float64>": pa.list_(pa.float64()),
    "list<string>": pa.list_(pa.string()),
}


def catalog_schema_spec() -> dict:
    return load_schema(CATALOG_SCHEMA_FILE)


def arrow_schema() -> pa.Schema:
    """The Arrow schema of a catalog row, from ``schemas/catalog-v1.json``."""
    spec = catalog_schema_spec()
    fields = [
        pa.field(c["name"], _TYPES[c["type"]], nullable=c.get("nullable", False) or True)
        for c in spec["columns"]
    ]
    metadata = {"mkdata:schema": f"catalog-v{spec['version']}", "mkdata:colorspace": "lin_srgb"}
    return pa.schema(fields, metadata=metadata)


def column_names() -> list[str]:
    return [c["name"] for c in catalog_schema_spec()["columns"]]


def _utc(stamp: pd.Timestamp) -> pd.Timestamp:
    return stamp.tz_convert("UTC") if stamp.tzinfo else stamp.tz_localize("UTC")


def rows_to_table(rows: list[dict]) -> pa.Table:
    """Rows (dicts) -> an Arrow table in schema order; missing keys are null, extra keys refused."""
    schema = arrow_schema()
    names = set(schema.names)
    for row in rows:
        extra = set(row) - names
        if extra:
            raise SchemaError(
                f"catalog row has columns not in {CATALOG_SCHEMA_FILE}: {sorted(extra)}"
            )
    columns = {}
    for f in schema:
        values = [row.get(f.name) for row in rows]
        if pa.types.is_timestamp(f.type):
            values = [None if v is None else _utc(pd.Timestamp(v)) for v in values]
        columns[f.name] = pa.array(values, type=f.type)
    return pa.table(columns, schema=schema)


def validate_table(table: pa.Table) -> None:
    """Check a catalog table against the schema file: every column, with its type."""
    schema = arrow_schema()
    for f in schema:
        if f.name not in table.column_names:
            raise SchemaError(f"catalog lacks column {f.name!r}")
        got = table.schema.field(f.name).type
        if f.name in ("label", "split"):
            continue  # partition columns come back as dictionary-encoded strings
        if got != f.type:
            raise SchemaError(f"catalog column {f.name!r} is {got}, schema says {f.type}")


def _fsync_dir(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def commit_catalog(dataset: str | Path, rows: list[dict]) -> Path:
    """Write ``rows`` as a new catalog snapshot and point ``DATASET/catalog`` at it atomically.

    Older snapshots are removed afterwards. Returns the snapshot folder.
    """
    dataset = Path(dataset)
    store = dataset / ".catalog"
    store.mkdir(parents=True, exist_ok=True)
    versions = sorted(int(p.name[1:]) for p in store.glob("v[0-9]*") if p.name[1:].isdigit())
    version = (versions[-1] + 1) if versions else 1
    snapshot = store / f"v{version:06d}"
    staging = store / f".staging-v{version:06d}-{os.getpid()}"
    if staging.exists():
        shutil.rmtree(staging)
    table = rows_to_table(sorted(rows, key=lambda r: r["id"]))
    try:
        staging.mkdir()
        if table.num_rows:
            groups = {}
            for i, (label, split) in enumerate(
                zip(table.column("label").to_pylist(), table.column("split").to_pylist())
            ):
                groups.setdefault((label, split), []).append(i)
            body = table.drop(["label", "split"])
            for (label, split), index in sorted(groups.items()):
                folder = staging / f"label={label}" / f"split={split}"
                folder.mkdir(parents=True)
                part = folder / "part-0.parquet"
                pq.write_table(body.take(pa.array(index)), part)
                with open(part, "rb+") as handle:
                    os.fsync(handle.fileno())
        else:
            # an empty catalog still has the columns
            pq.write_table(table, staging / "part-0.parquet")
        _fsync_dir(staging)
    except (OSError, pa.ArrowException) as exc:
        shutil.rmtree(staging, ignore_errors=True)
        reason = getattr(exc, "strerror", None) or (
            str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        )
        raise SchemaError(
            f"cannot write the catalog ({reason}); the previous catalog is kept", dataset
        ) from None
    os.replace(staging, snapshot)
    link = dataset / "catalog"
    tmp_link = dataset / f".catalog-link-{os.getpid()}"
    if tmp_link.is_symlink() or tmp_link.exists():
        tmp_link.unlink()
    os.symlink(os.path.relpath(snapshot, dataset), tmp_link)
    if link.exists() and not link.is_symlink():
        raise SchemaError(
            "catalog is a real folder, not a snapshot link: not a dataset of this mkdata", link
        )
    os.replace(tmp_link, link)
    _fsync_dir(dataset)
    for old in store.iterdir():
        if old != snapshot and (old.name.startswith("v") or old.name.startswith(".staging")):
            shutil.rmtree(old, ignore_errors=True)
    return snapshot


def parse_manifest(text: str | bytes, where) -> dict:
    """The manifest (``dataset.json``) from its text: a JSON object, or a one-line
    :class:`~mkdata.errors.SchemaError` naming ``where``."""
    try:
        data = json.loads(text)
    except (ValueError, UnicodeDecodeError) as exc:
        raise SchemaError(f"dataset.json is not valid JSON ({exc})", where) from None
    if not isinstance(data, dict):
        raise SchemaError(f"dataset.json is not a JSON object (a {type(data).__name__})", where)
    return data


def read_catalog(
    dataset: str | Path, where: str | None = None, columns: list[str] | None = None
) -> pd.DataFrame:
    """The catalog of a dataset as a DataFrame, optionally filtered (``"label == 'makeup' and
    recon_rmse < 0.05"``, the grammar of :mod:`mkdata.dataset.where`, never pandas' query) and
    reduced to ``columns``.

    Raises:
        SchemaError: not a dataset (no catalog), an unknown column, or a bad query.
    """
    from mkdata.dataset.store import CATALOG_OBJECT, open_store

    store = open_store(dataset)
    try:
        if store is not None:  # one Parquet object (mkdata.dataset.store)
            if not store.exists(CATALOG_OBJECT):
                raise SchemaError("no catalog here (build one with mkdata build)", dataset)
            frame = pd.read_parquet(store.url_of("catalog"), storage_options=store.storage_options)
        else:
            dataset = Path(dataset)
            link = dataset / "catalog"
            if not link.exists():
                raise SchemaError("no catalog here (build one with mkdata build)", dataset)
            frame = pd.read_parquet(link)
    except (pa.ArrowException, OSError) as exc:
        reason = str(exc).splitlines()[0][:200] if str(exc) else type(exc).__name__
        raise SchemaError(
            f"the catalog cannot be read ({reason}); a rerun of mkdata build writes it again from "
            "the samples' rows",
            dataset,
        ) from None
    for name in ("label", "split"):
        if name in frame:
            frame[name] = frame[name].astype(str)
    frame = frame[[c for c in column_names() if c in frame.columns]]
    frame = frame.sort_values("id").reset_index(drop=True)
    if where:
        from mkdata.dataset.where import filter_frame

        try:
            frame = filter_frame(frame, where).reset_index(drop=True)
        except SchemaError as exc:
            raise SchemaError(exc.reason, dataset) from None
    if columns:
        unknown = [c for c in columns if c not in frame.columns]
        if unknown:
            raise SchemaError(
                f"unknown columns {unknown}; known: {', '.join(frame.columns)}", dataset
            )
        frame = frame[columns]
    return frame


def load_textures(
    dataset: str | Path, row, layers: list[str] | None = None
) -> dict[str, np.ndarray]:
    """The UV layers (H, W, C) float32 of one catalog row (a Series or dict with ``exr_path``), of
    a dataset folder or of a dataset on an object store (the EXR is downloaded first)."""
    from mkdata.dataset.store import open_store
    from mkdata.io.exr import read_exr

    exr_path = row["exr_path"]
    if exr_path is None or (isinstance(exr_path, float) and np.isnan(exr_path)):
        raise SchemaError(f"sample {row['id']} has no textures (status {row['status']})")
    store = open_store(dataset)
    if store is not None:
        import tempfile

        with tempfile.TemporaryDirectory(prefix="mkdata-exr-") as scratch:
            exr = read_exr(store.download(exr_path, Path(scratch) / "materials.exr"))
    else:
        exr = read_exr(Path(dataset) / exr_path)
    names = layers or list(exr.layers)
    missing = [n for n in names if n not in exr.layers]
    if missing:
        raise SchemaError(f"no layers {missing} in the EXR", Path(dataset) / exr_path)
    return {n: exr.layer(n) for n in names}


class TextureDataset:
    """A torch ``Dataset`` over the ok rows of a catalog: item i is a dict of (C, N, N) float32
    tensors (the requested layers) plus ``id``.

    Example::

        ds = TextureDataset("my-dataset", layers=["albedo", "bare"], where="label == 'makeup'")
        loader = torch.utils.data.DataLoader(ds, batch_size=8, shuffle=True)
    """

    def __init__(self, dataset: str | Path, layers: list[str], where: str | None = None) -> None:
        self.dataset = dataset if "://" in str(dataset) else Path(dataset)
        frame = read_catalog(dataset, where)
        self.frame = frame[frame["status"] == "ok"].reset_index(drop=True)
        self.layers = list(layers)

    def __len__(self) -> int:
        return len(self.frame)

    def __getitem__(self, index: int) -> dict:
        import torch

        row = self.frame.iloc[index]
        textures = load_textures(self.dataset, row, self.layers)
        item = {
            k: torch.from_numpy(np.ascontiguousarray(v.transpose(2, 0, 1)))
            for k, v in textures.items()
        }
        item["id"] = row["id"]
        return item


def bare_face_textures(paths, *, where: str = "label == 'non-makeup'"):
    """``(name, albedo (N, N, 3), visibility (N, N) or None, uv_layout)`` of bare faces: the rows
    of a dataset of ``mkdata build`` that match ``where`` (status ok), or every ``materials.exr``
    below a folder of ``mkdata run`` / ``decompose`` outputs (the caller names bare faces)."""
    from mkdata.errors import ConfigError, SchemaError
    from mkdata.io.exr import read_exr

    for root in map(Path, paths):
        if (root / "catalog").exists():
            frame = read_catalog(root, f"status == 'ok' and ({where})")
            for _, row in frame.iterrows():
                exr = read_exr(root / row["exr_path"])
                vis = exr.layers.get("visibility")
                yield (
                    str(row["source_path"]),
                    exr.layer("albedo"),
                    None if vis is None else vis[..., 0],
                    row["uv_layout"],
                )
            continue
        files = [root] if root.suffix == ".exr" else sorted(root.rglob("materials.exr"))
        if not files:
            raise ConfigError("no dataset (catalog) and no materials.exr here", root)
        for file in files:
            exr = read_exr(file)
            if "albedo" not in exr.layers:
                raise SchemaError("materials.exr has no 'albedo' layer", file)
            vis = exr.layers.get("visibility")
            yield (
                str(file.parent),
                exr.layer("albedo"),
                None if vis is None else vis[..., 0],
                exr.attributes.get("mkdata:uv_layout", "mp468-v1"),
            )
