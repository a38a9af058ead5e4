"""The two passes of one ``mkdata build`` under the dataset's lock, and what they commit.

:func:`mkdata.dataset.build.build_dataset` checks the options, the source and the dataset, then
hands a :class:`BuildRun` the rows it has: the first pass decomposes and extracts the samples to
build, the second extracts again those whose extractor is not the one asked for (with
``prior:dataset``, after fitting the bare-skin subspaces) or whose extraction revision is not this
mkdata's (:mod:`mkdata.makeup.revision`: an upgrade that changes the extraction). Both commit the
catalog and the manifest from the journal as rows come in, and again at the end (also on Ctrl-C).
"""

from __future__ import annotations

import time
import uuid
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass, field
from typing import Any

from mkdata import __version__
from mkdata.color import LINEAR_COLORSPACE
from mkdata.dataset.bare_subspaces import DATASET_SPEC, Assignment, model_file, plan_subspaces
from mkdata.dataset.catalog import CATALOG_SCHEMA_FILE
from mkdata.dataset.ingest import Ingest
from mkdata.dataset.journal import JOURNAL_ONLY, now_utc
from mkdata.dataset.worker import reextract_sample, sample_row_base

DATASET_SCHEMA = "mkdata-dataset-v1"


@dataclass
class BuildSummary:
    dataset: str
    total: int = 0
    built: int = 0
    reused: int = 0
    ok: int = 0
    failed: int = 0
    skipped: int = 0
    seconds: float = 0.0
    problems: dict = field(default_factory=dict)
    failures: list = field(default_factory=list)
    reextracted: int = 0
    reextract_failures: list = field(default_factory=list)
    bare_subspace: dict | None = None

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass
class BuildRun:
    """One ``build_dataset`` under the dataset's lock: the rows it has, the catalog commits, and
    its two passes.

    Attributes:
        rows: id -> the journal row of every sample with one (built now or before).
        execute: :func:`~mkdata.dataset.executors.execute` with the build's executor settings.
    """

    loc: Any
    ingest: Ingest
    config: Any
    common: dict
    extractor_id: str
    summary: BuildSummary
    rows: dict
    started: float
    execute: Callable
    commit_every_s: float

    def commit(self) -> list[dict]:
        """Commit the catalog and the manifest from the rows; returns the catalog rows."""
        committed = _catalog_rows(self.ingest, self.rows, self.common)
        self.loc.commit_catalog(committed)
        _write_manifest(
            self.loc,
            self.ingest,
            self.config,
            {**self.common, "extractor_id": self.extractor_id},
            committed,
            self.summary,
            self.started,
        )
        return committed

    def first_pass(self, todo: list, tasks: list[dict], on_row) -> None:
        """Decompose and extract the samples of ``tasks``; committed also on Ctrl-C."""
        summary = self.summary

        def built(row: dict) -> None:
            self.rows[row["id"]] = row
            summary.built += 1
            if on_row is not None:
                on_row(row)

        results = self.execute(tasks)
        try:
            _consume(results, built, self.commit, self.commit_every_s)
        finally:
            # also on Ctrl-C: the workers are stopped first (closing the executor's generator),
            # so that none writes a row after the journal is read; then what was built is
            # committed
            close = getattr(results, "close", None)
            if close is not None:
                close()
            todo_ids = {s.id for s in todo}
            journal = self.loc.read_journal(ids=todo_ids)
            self.rows.update({k: v for k, v in journal.items() if k in todo_ids})
            committed = _catalog_rows(self.ingest, self.rows, self.common)
            summary.ok = sum(r["status"] == "ok" for r in committed)
            summary.failed = sum(r["status"] == "failed" for r in committed)
            summary.skipped = sum(r["status"] == "skipped" for r in committed)
            summary.failures = [
                {"id": r["id"], "source_path": r["source_path"], "error": r["error"]}
                for r in committed
                if r["status"] == "failed"
            ]
            summary.problems = self.ingest.counts()["problems"]
            summary.seconds = time.perf_counter() - self.started
            self.commit()
            self.loc.collect_garbage({r["id"]: r for r in committed})

    def second_pass(self, extractor: str, subspaces: dict, on_reextract) -> None:
        """Re-extract every ok sample of this build hash whose extractor is not the one asked
        for (with ``prior:dataset``, after fitting the bare-skin subspaces; ``subspaces``: the
        keyword settings of :func:`~mkdata.dataset.bare_subspaces.plan_subspaces`), or whose
        extraction revision is not the running code's."""
        loc, summary, rows = self.loc, self.summary, self.rows
        ids = {s.id: s for s in self.ingest.samples}
        ok_rows = [
            rows[i]
            for i in ids
            if i in rows
            and rows[i].get("status") == "ok"
            and rows[i].get("build_hash") == self.common["build_hash"]
        ]
        if extractor == DATASET_SPEC:
            plan = plan_subspaces(
                loc.location,
                ok_rows,
                **subspaces,
                models_root=loc.models_root,
                spec_root=loc.model_spec_root(),
            )
            loc.publish_models(plan.files)
            summary.bare_subspace = plan.record
            wanted = plan.assignments
        else:
            plan = None
            wanted = {r["id"]: Assignment(extractor, self.extractor_id) for r in ok_rows}
        revision = self.common["extraction_revision"]
        redo = [
            r
            for r in ok_rows
            if r.get("extractor") != wanted[r["id"]].identity
            or r.get("extraction_revision") != revision
        ]
        tasks = [
            {
                **self.common,
                "sample": asdict(ids[r["id"]]),
                "row": r,
                "extractor": wanted[r["id"]].spec,
                "extractor_id": wanted[r["id"]].identity,
            }
            for r in redo
        ]
        on_done = on_reextract(len(tasks)) if on_reextract is not None and tasks else None

        def reextracted(row: dict) -> None:
            if "reextract_error" in row:
                summary.reextract_failures.append(
                    {
                        "id": row["id"],
                        "source_path": row["source_path"],
                        "error": row.pop("reextract_error"),
                    }
                )
            else:
                rows[row["id"]] = row
                summary.reextracted += 1
            if on_done is not None:
                on_done(row)

        try:
            if tasks:
                _consume(
                    self.execute(tasks, function=reextract_sample),
                    reextracted,
                    self.commit,
                    self.commit_every_s,
                )
        finally:
            journal = loc.read_journal(ids={r["id"] for r in redo})
            rows.update({r["id"]: journal[r["id"]] for r in redo if r["id"] in journal})
            summary.seconds = time.perf_counter() - self.started
            committed = self.commit()
            loc.collect_garbage({r["id"]: r for r in committed})
            in_use = {model_file(r.get("extractor", "")) for r in committed} - {None}
            loc.remove_unused_models(in_use | set(plan.files if plan is not None else ()))


def _consume(
    results: Iterator[dict],
    handle: Callable[[dict], None],
    commit: Callable[[], None],
    every_s: float,
) -> None:
    """Hand each row to ``handle`` as it comes, committing the catalog every ``every_s`` seconds."""
    last = time.monotonic()
    for row in results:
        handle(row)
        if time.monotonic() - last > every_s:
            commit()
            last = time.monotonic()


def _catalog_rows(ingest: Ingest, rows: dict[str, dict], common: dict) -> list[dict]:
    """One row per ingested sample: its built row with the ingest's current metadata, or a
    ``skipped`` row when it is not built yet."""
    out = []
    for sample in ingest.samples:
        meta = sample_row_base(asdict(sample), common)
        row = rows.get(sample.id)
        if row is None:
            meta["error"] = "not built yet (--limit, or the build was interrupted)"
            out.append(meta)
            continue
        row = {k: v for k, v in row.items() if k not in JOURNAL_ONLY}
        for key in ("source_path", "duplicate_paths", "label", "split", "mask_path", "mask_labels"):
            row[key] = meta[key]
        out.append(row)
    return out


def _write_manifest(
    loc,
    ingest: Ingest,
    config,
    common: dict,
    rows: list[dict],
    summary: BuildSummary,
    started: float,
) -> None:
    old = loc.read_manifest() or {}
    status = {s: sum(r["status"] == s for r in rows) for s in ("ok", "failed", "skipped")}
    manifest = {
        "schema": DATASET_SCHEMA,
        "id": old.get("id", uuid.uuid4().hex),
        "catalog_schema": CATALOG_SCHEMA_FILE,
        "exr_schema": "exr-v1",
        "created": old.get("created", now_utc()),
        "updated": now_utc(),
        "source": common["source_url"] or common["source"],
        "recipe": ingest.recipe.to_dict(),
        "pipeline": config.name,
        "pipeline_source": config.source,
        "config": config.resolved(),
        "config_hash": common["config_hash"],
        "build_hash": common["build_hash"],
        "extractor": common["extractor_id"],
        "extraction_revision": common["extraction_revision"],
        "bare_subspace": summary.bare_subspace
        if summary.bare_subspace is not None
        else old.get("bare_subspace"),
        "uv_layout": common["uv_layout"],
        "uv_size": common["uv_size"],
        "colorspace": LINEAR_COLORSPACE,
        "mkdata_version": __version__,
        "git_commit": common["git_commit"],
        "counts": {**ingest.counts(), "status": status},
        "problems": [p.to_dict() for p in ingest.problems],
        "last_build": {
            "executor": common["executor"],
            "device": common["device"],
            "follow_links": common.get("follow_links", False),
            "built": summary.built,
            "reused": summary.reused,
            "seconds": time.perf_counter() - started,
        },
    }
    loc.write_manifest(manifest)
