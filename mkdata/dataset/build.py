"""``mkdata build``: every sample of a source through the pipeline (unwrap, decompose, extract),
into one dataset folder with a Parquet catalog.

Crash safety comes from the order of writes, each of them atomic:

1. a worker writes a sample's EXR and thumbnails into a hidden staging folder and renames it to
   ``samples/<id>/<version>/`` (a new name each build, so nothing already referenced changes);
2. then it writes the journal row ``rows/<id>.json`` (atomic replace);
3. the driver commits catalog snapshots from the journal (``mkdata.dataset.catalog``) and only
   then deletes sample versions that no row refers to.

A kill at any point leaves staging leftovers (removed by the next run under the lock) and, at
worst, built samples not yet in the catalog (the next run commits them without rebuilding).
A second build on the same dataset is refused by an ``flock`` on ``DATASET/.lock``, which the
kernel releases when its holder dies.
"""

from __future__ import annotations

import functools
import os
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, fields
from pathlib import Path

from mkdata.dataset.bare_subspaces import COMPONENTS as BARE_COMPONENTS
from mkdata.dataset.bare_subspaces import (
    DATASET_SPEC,
    current_full,
)
from mkdata.dataset.bare_subspaces import FLIP as BARE_FLIP
from mkdata.dataset.bare_subspaces import FOLDS as BARE_FOLDS
from mkdata.dataset.bare_subspaces import MIN_FACES as BARE_MIN_FACES
from mkdata.dataset.executors import (
    MAX_WORKER_DEATHS,
    check_main_guard,
    check_ray_address,
    execute,
    run_local,
    run_ray,
)
from mkdata.dataset.ingest import Ingest, problem_count, scan_source
from mkdata.dataset.journal import (
    JOURNAL_ONLY,
    DatasetLock,
    DatasetLockedError,
    DatasetMismatchError,
    file_records,
    read_journal,
    verify_row,
)
from mkdata.dataset.locations import dataset_location
from mkdata.dataset.passes import DATASET_SCHEMA, BuildRun, BuildSummary
from mkdata.dataset.provenance import (
    build_hash,
    dependency_versions,
    extractor_identity,
    git_commit,
)
from mkdata.dataset.store import is_url
from mkdata.dataset.thumbnails import THUMBNAILS, final_texture, write_thumbnails
from mkdata.dataset.worker import build_sample, reextract_sample, sample_row_base, worker_init
from mkdata.errors import ConfigError, check_number
from mkdata.face_setup import FaceSetup, resolve_face_setup
from mkdata.io.files import holds
from mkdata.makeup.revision import extraction_revision
from mkdata.runtime import default_threads, share_cpus

#: what ``from mkdata.dataset.build import ...`` has always given (the parts now live in provenance,
#: journal, worker, thumbnails, executors and passes)
__all__ = [
    "BuildOptions",
    "BuildSummary",
    "DATASET_SCHEMA",
    "DatasetLock",
    "DatasetLockedError",
    "DatasetMismatchError",
    "JOURNAL_ONLY",
    "MAX_WORKER_DEATHS",
    "THUMBNAILS",
    "build_dataset",
    "build_hash",
    "build_sample",
    "dependency_versions",
    "extractor_identity",
    "file_records",
    "final_texture",
    "git_commit",
    "read_journal",
    "reextract_sample",
    "run_local",
    "run_ray",
    "sample_row_base",
    "verify_row",
    "worker_init",
    "write_thumbnails",
]


def _nothing_to_build(ingest: Ingest) -> str:
    """The error of a new dataset whose source holds no image to build, with what the scan
    refused or could not read."""
    kinds = ingest.counts()["problems"]
    found = "; ".join(problem_count(kind, n) for kind, n in kinds.items())
    hint = ""
    if "symlink_outside" in kinds:
        example = next(p for p in ingest.problems if p.kind == "symlink_outside")
        hint = f", e.g. {example.path}: such a link is followed only with --follow-links"
    message = "no images here: nothing to build (a new dataset is not made)"
    return message + (f"; the scan found {found}{hint}" if found else "")


@dataclass(frozen=True)
class BuildOptions:
    """How ``mkdata build`` builds a dataset (its options, as one object).

    Attributes:
        layout: the source's layout (``auto``, ``mt``, ``ladn``, ``celebamask-hq``, ``folder`` or a
            recipe TOML file).
        pipeline: preset name or TOML file (recorded as given).
        extractor: ``prior:dataset`` (default), or any spec of ``mkdata extract``.
        workers: worker processes / Ray tasks at once (None: the CPU cores).
        executor: ``local`` or ``ray``; ``ray_address``: a running cluster (None: a local Ray).
        gpus_per_task: GPUs each Ray task declares.
        limit: build at most this many new samples.
        device: torch device of the workers.
        force, retry_failed, verify: rebuild everything / also the failed samples / check every
            reused file's sha256.
        uv_layout, flame_dir: the UV layout and the FLAME folder (``face_model`` flame).
        setup: a resolved :class:`~mkdata.face_setup.FaceSetup`; when given it replaces
            ``pipeline``, ``uv_layout`` and ``flame_dir``.
        threads: torch threads of each worker, fixed for the build (None: the cores divided by
            the workers, at least 1; a Ray task: 1, the CPU it declares).
        commit_every_s: seconds between catalog commits while building.
        bare_min_faces, bare_components, bare_folds, bare_flip: the ``prior:dataset`` subspaces
            (:mod:`mkdata.dataset.bare_subspaces`).
        source_cache: the cache folder the mirror of a source on an object store goes in, one
            sub-folder per URL (None: the default of :mod:`mkdata.dataset.sources`).
        follow_links: follow symlinks that lead out of the source folder (refused by default:
            :func:`~mkdata.dataset.ingest.scan_source`).
    """

    layout: str = "auto"
    pipeline: str = "preview"
    extractor: str = DATASET_SPEC
    workers: int | None = None
    executor: str = "local"
    ray_address: str | None = None
    gpus_per_task: float = 0.0
    limit: int | None = None
    device: str = "cpu"
    force: bool = False
    retry_failed: bool = False
    verify: bool = False
    uv_layout: str = "mp468-v1"
    flame_dir: str | Path | None = None
    setup: FaceSetup | None = None
    threads: int | None = None
    commit_every_s: float = 10.0
    bare_min_faces: int = BARE_MIN_FACES
    bare_components: int = BARE_COMPONENTS
    bare_folds: int = BARE_FOLDS
    bare_flip: bool = BARE_FLIP
    source_cache: str | Path | None = None
    follow_links: bool = False

    def __post_init__(self) -> None:
        if self.executor not in ("local", "ray"):
            raise ConfigError(f"--executor must be local or ray, got {self.executor!r}")
        check_number("--workers", self.workers, at_least=0)
        check_number("--gpus-per-task", self.gpus_per_task, at_least=0)
        check_number("--limit", self.limit, at_least=0)
        check_number("--threads", self.threads, at_least=1)
        check_number("commit_every_s", self.commit_every_s, above=0)
        check_number("--bare-min-faces", self.bare_min_faces, at_least=1)
        check_number("--bare-components", self.bare_components, at_least=1)
        check_number("--bare-folds", self.bare_folds, at_least=2)

    def face_setup(self) -> FaceSetup:
        """The setup of this build (resolved here when not given: fails early on a bad preset,
        layout or FLAME folder)."""
        if self.setup is not None:
            return self.setup
        return resolve_face_setup(
            str(self.pipeline),
            uv_layout=None if self.flame_dir else self.uv_layout,
            face_model="flame" if self.flame_dir else "mediapipe",
            flame_dir=self.flame_dir,
        )


def build_dataset(
    source: str | Path,
    dataset: str | Path,
    options: BuildOptions | None = None,
    *,
    on_ingest: Callable[[Ingest, int], None] | None = None,
    on_row: Callable[[dict], None] | None = None,
    on_reextract: Callable[[int], Callable[[dict], None]] | None = None,
    on_mirror: Callable[[int, int], None] | None = None,
    **settings,
) -> BuildSummary:
    """Build (or complete, or update) the dataset ``dataset`` from the images under ``source``.

    ``options`` is a :class:`BuildOptions`; its fields may also be given as keywords
    (``build_dataset(src, out, pipeline="eg2023", workers=2)``). The callbacks report progress:
    ``on_ingest(ingest, n_to_build)``, ``on_row(row)`` per built sample, ``on_reextract(n)``
    returning a per-row callback of the second pass, ``on_mirror(done, total)`` per file of a
    source on an object store brought into its mirror.

    Two passes. The first decomposes (and extracts) the samples whose input hash or build hash
    changed (``force``: all; ``retry_failed``: also the failed ones; failures of the machine, a
    full disk, memory or a worker that died, are retried always; ``verify``: check the sha256 of
    every reused sample's files, not just their sizes). The second re-extracts, from
    their EXRs, the ok samples whose extractor is not the one asked for; with ``prior:dataset``
    (the default) that is the prior extractor with the bare-skin subspaces of the dataset's own
    non-makeup faces (:mod:`mkdata.dataset.bare_subspaces`; at least ``bare_min_faces`` of them,
    ``bare_components`` components, ``bare_folds`` folds; fewer: the plain prior). See the module
    docstring for the crash safety.

    Raises:
        DatasetLockedError: another build runs on ``dataset``.
        DatasetMismatchError: ``dataset`` was built from another source or in another UV space.
        ConfigError: a bad source, recipe, preset or executor.
    """
    o = _build_options(options, settings)
    setup = o.face_setup()
    config, uv_layout = setup.config, setup.uv_layout
    started = time.perf_counter()
    # a source on an object store is scanned through its local mirror (mkdata.dataset.sources);
    # workers that cannot see the mirror fetch their sample's files from the URL
    source_url = str(source).rstrip("/") if is_url(source) else None
    source = Path(source) if source_url is None else None
    loc = dataset_location(dataset)
    workers = os.cpu_count() or 1 if o.workers is None else o.workers
    # a fixed number of threads per worker for the whole build: results depend (in their last
    # digits, amplified by the optimisation) on how many threads computed them, so a dataset must
    # not depend on what else ran on the machine. Ray tasks use the CPUs they declare.
    if o.executor == "ray":
        threads = o.threads or 1
    else:
        threads = o.threads or default_threads(max(1, workers))
    if workers == 0:
        share_cpus(threads)
    elif o.executor != "ray":
        check_main_guard()
    if o.executor == "ray":
        check_ray_address(o.ray_address)  # before the dataset is touched
    extractor = _resolve_extractor(o.extractor, loc)
    # the first pass of prior:dataset runs the plain prior: the subspaces need the decompositions
    first_pass = "prior" if extractor == DATASET_SPEC else extractor
    digest = build_hash(config, uv_layout)
    if source is not None and not loc.remote and holds(loc.path, source):
        # a dataset inside its source is skipped by the scan; one that holds its source is not
        raise ConfigError(
            "the dataset would hold its own source (its thumbnails would be read as "
            "portraits by the next build): give an -o that is not the source or a folder "
            "above it",
            loc.path,
        )
    loc.check_writable()
    source_name = source_url or str(source.resolve())

    try:
        with loc.lock():
            manifest = loc.read_manifest()
            _check_manifest(manifest, source_name, source_url, uv_layout, str(loc))
            if source_url is not None:  # after the checks above: a mismatch downloads nothing
                from mkdata.dataset.sources import mirror_source

                source = mirror_source(source_url, o.source_cache, progress=on_mirror)
            ingest = scan_source(source, o.layout, follow_links=o.follow_links)
            if manifest is None and not ingest.samples:
                # a new dataset of nothing: most likely a wrong folder, or a folder of links
                raise ConfigError(_nothing_to_build(ingest), source_url or source)
            loc.prepare()
            journal = loc.read_journal(verify=o.verify)
            common = {
                "dataset": loc.location,
                "source": str(source.resolve()),
                "source_url": source_url,
                "source_cache": None
                if o.source_cache is None
                else str(Path(o.source_cache).resolve()),
                "pipeline": str(o.pipeline),
                "pipeline_name": config.name,
                "config_hash": config.config_hash,
                "build_hash": digest,
                "extractor": first_pass,
                "extractor_id": extractor_identity(first_pass),
                "extraction_revision": extraction_revision(),
                "device": o.device,
                "uv_layout": uv_layout,
                "uv_size": config.uv_size,
                "git_commit": git_commit(),
                "dependencies": dependency_versions(),
                "parent_pid": os.getpid(),
                "executor": o.executor,
                "follow_links": o.follow_links,
                "setup": setup,
            }
            todo, reuse = _samples_to_build(ingest, journal, digest, o)
            tasks = [{**common, "sample": asdict(sample)} for sample in todo]
            if extractor == DATASET_SPEC:
                loc.models_ready()
                full = current_full(
                    loc.models_root, (manifest or {}).get("bare_subspace"), loc.model_spec_root()
                )
                if full is not None:
                    # new makeup faces get the current full subspace now: no second extraction
                    # unless the non-makeup faces change
                    for task in tasks:
                        if task["sample"]["label"] != "non-makeup":
                            task.update(extractor=full.spec, extractor_id=full.identity)
            if on_ingest is not None:
                on_ingest(ingest, len(tasks))
            run = BuildRun(
                loc=loc,
                ingest=ingest,
                config=config,
                common=common,
                extractor_id=extractor_identity(extractor),
                summary=BuildSummary(
                    dataset=str(loc), total=len(ingest.samples), reused=len(reuse)
                ),
                # rows of an older config stay in the catalog (with their provenance) until
                # rebuilt
                rows={
                    s.id: journal[s.id]
                    for s in ingest.samples
                    if s.id in journal and journal[s.id].get("input_sha256") == s.input_sha256
                },
                started=started,
                execute=functools.partial(
                    execute,
                    executor=o.executor,
                    workers=workers,
                    ray_address=o.ray_address,
                    gpus_per_task=o.gpus_per_task,
                    threads=threads,
                ),
                commit_every_s=o.commit_every_s,
            )
            run.commit()
            run.first_pass(todo, tasks, on_row)
            subspaces = dict(
                components=o.bare_components,
                min_faces=o.bare_min_faces,
                folds=o.bare_folds,
                flip=o.bare_flip,
            )
            run.second_pass(extractor, subspaces, on_reextract)
            return run.summary
    finally:
        loc.close()


def _build_options(options: BuildOptions | None, settings: dict) -> BuildOptions:
    """``build_dataset``'s options: the object given, or one made of its keyword settings."""
    if options is None:
        known = {f.name for f in fields(BuildOptions)}
        unknown = sorted(set(settings) - known)
        if unknown:
            raise TypeError(f"build_dataset() got unexpected keyword arguments {unknown}")
        return BuildOptions(**settings)
    if settings:
        raise TypeError("build_dataset() takes either a BuildOptions or keyword settings, not both")
    return options


def _resolve_extractor(spec: str, loc) -> str:
    """The extractor spec fixed for this build (``prior:OTHER_DATASET`` -> its subspace file);
    ``prior:DATASET`` naming the dataset being built is refused."""
    from mkdata.dataset.bare_subspaces import resolve_extractor_spec

    if (
        spec.startswith("prior:")
        and spec != DATASET_SPEC
        and not loc.remote
        and Path(spec.removeprefix("prior:")).resolve() == loc.path.resolve()
    ):
        raise ConfigError(
            "--extractor prior:DATASET names the dataset being built: use prior:dataset", loc.path
        )
    return resolve_extractor_spec(spec)


def _check_manifest(
    manifest: dict | None, source_name: str, source_url: str | None, uv_layout: str, dataset: str
) -> None:
    """Refuse to add to a dataset built from another source or in another UV space."""
    if manifest is None:
        return
    built_from = manifest.get("source")
    if built_from and (
        built_from != source_name
        if is_url(built_from) or source_url
        else Path(built_from).resolve() != Path(source_name)
    ):
        raise DatasetMismatchError(
            f"dataset was built from {built_from}, not {source_name}: use another -o", dataset
        )
    if manifest.get("uv_layout") and manifest["uv_layout"] != uv_layout:
        raise DatasetMismatchError(
            f"dataset is in UV space {manifest['uv_layout']}, this build is in {uv_layout}: "
            "mixing UV spaces is refused",
            dataset,
        )


def _samples_to_build(ingest: Ingest, journal: dict, digest: str, o: BuildOptions):
    """(samples to build, {id: journal row reused}): a sample is reused when its input and build
    hashes are the journal's and it ended ok or failed (unless ``force``; a failure is retried
    with ``retry_failed``, and always when the machine caused it)."""
    todo, reuse = [], {}
    for sample in ingest.samples:
        old = journal.get(sample.id)
        fresh = (
            old is not None
            and old.get("input_sha256") == sample.input_sha256
            and old.get("build_hash") == digest
            and old.get("status") in ("ok", "failed")
            and not (
                old.get("status") == "failed"
                and (o.retry_failed or old.get("failure") == "environment")
            )
        )
        if fresh and not o.force:
            reuse[sample.id] = old
        else:
            todo.append(sample)
    if o.limit is not None:
        todo = todo[: max(0, o.limit)]
    return todo, reuse
