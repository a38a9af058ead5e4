"""One sample in a build worker: unwrap, decompose and extract it with the build's
:class:`~mkdata.face_setup.FaceSetup` (sent inside the task), write its files into a staging
folder, publish them as a new version and write the journal row. Also the re-extraction of a
built sample, and what every worker process does before its first task."""

from __future__ import annotations

import json
import os
import shutil
import socket
import time
from pathlib import Path

import numpy as np

from mkdata import __version__
from mkdata.color import LINEAR_COLORSPACE
from mkdata.dataset.catalog import write_json_atomic
from mkdata.dataset.journal import now_utc, staged_records, write_journal_row
from mkdata.dataset.store import dataset_io, is_url, open_store
from mkdata.dataset.thumbnails import final_texture, write_thumbnails
from mkdata.errors import MkdataError

_CACHE: dict = {}


def _worker_state(setup, device: str) -> dict:
    """What a worker makes once from its tasks' :class:`~mkdata.face_setup.FaceSetup`: the geometry
    backend, the raster (at the first sample) and the extractors, by spec. A task with another
    setup replaces them."""
    key = (setup.key, str(device))
    if key not in _CACHE:
        for old in _CACHE.values():
            old["detector"].close()
        _CACHE.clear()
        _CACHE[key] = {
            "setup": setup,
            "config": setup.config,
            "layout": setup.layout,
            "detector": setup.detector(),
            "extractors": {},
            "raster": None,
        }
    return _CACHE[key]


def _extractor(state: dict, spec: str, device: str):
    """The extractor of a spec, loaded once per worker. A model file on an object store
    (``prior:s3://.../models/bare-....npz``, a remote dataset's subspace) is downloaded first."""
    from mkdata.steps.extract import load_extractor

    if spec not in state["extractors"]:
        local = spec
        prefix, file = ("prior:", spec[6:]) if spec.startswith("prior:") else ("", spec)
        if is_url(file):
            import tempfile

            parent, _, name = file.rpartition("/")
            path = Path(tempfile.gettempdir()) / f"mkdata-models-{os.getuid()}" / name
            if not path.is_file():
                open_store(parent).download(name, path)
            local = f"{prefix}{path}"
        state["extractors"][spec] = load_extractor(local, device=device)
    return state["extractors"][spec]


def source_file(task: dict, rel: str, sha256: str | None = None) -> Path:
    """A file of the build's source as this node sees it (:func:`mkdata.dataset.sources.locate`)."""
    from mkdata.dataset.sources import locate

    return locate(
        task["source"],
        rel,
        url=task.get("source_url"),
        sha256=sha256,
        cache=task.get("source_cache"),
    )


def _unwrap(task: dict, state: dict):
    """Step 0 of a task's sample (deterministic: a re-extraction redoes it to render the result)."""
    from mkdata.steps.unwrap import unwrap_portrait

    sample = task["sample"]
    image = source_file(task, sample["source_path"], sample["input_sha256"])
    mask = source_file(task, sample["mask_path"]) if sample["mask_path"] else None
    unwrapped = unwrap_portrait(
        image,
        config=state["config"],
        detector=state["detector"],
        layout=state["layout"],
        raster=state["raster"],
        mask_path=mask,
        labels=sample["mask_labels"] or "celebamask19",
        device=task["device"],
    )
    state["raster"] = unwrapped.raster
    return unwrapped


def _set_parent_death_signal() -> None:
    """Linux: die with the driver (so no orphan writes into a dataset after a kill -9)."""
    try:
        import ctypes
        import signal

        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        libc.prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def _worker_setup(threads: int | None) -> None:
    """What every build worker, local or Ray, does before its first task: its seat among the
    processes computing on its machine with ``threads`` threads, fixed for the build (None: its
    share of the cores; :func:`mkdata.runtime.share_cpus`), and freed memory kept for reuse."""
    from mkdata.runtime import keep_freed_memory, share_cpus

    share_cpus(threads)
    keep_freed_memory()


def worker_init(threads: int | None = None, driver_pid: int | None = None) -> None:
    """Initializer of a local build worker process: die with the driver, then :func:`_worker_setup`.

    The death signal only covers a driver that dies after it is set. A spawned worker spends
    seconds importing before it gets here, and a driver killed in that window leaves it an
    orphan that would wait for tasks forever (or run one already queued and write into the
    dataset). So a worker whose parent is no longer ``driver_pid`` exits at once.
    """
    _set_parent_death_signal()
    if driver_pid is not None and os.getppid() != driver_pid:
        os._exit(1)
    _worker_setup(threads)


def _makeup_columns(made, raster) -> dict:
    """The catalog's summary of a sample's extraction: 1 - A over the UV skin."""
    one_minus_a = (1 - made.alpha[0])[raster.masks["skin"]]
    return {
        "makeup_coverage": float((one_minus_a > 0.1).float().mean()),
        "mean_alpha": float(1 - one_minus_a.mean()),
        "mean_makeup": float(one_minus_a.mean()),
    }


def _exr_attributes(task: dict, unwrapped, config) -> dict:
    sample = task["sample"]
    return {
        "mkdata:uv_layout": unwrapped.layout.name,
        "mkdata:source": sample["source_path"],
        "mkdata:pipeline": config.name,
        "mkdata:config_hash": config.config_hash,
        "mkdata:extractor": task["extractor_id"],
        "mkdata:extraction_revision": task["extraction_revision"],
        "mkdata:sample_id": sample["id"],
        "mkdata:build_hash": task["build_hash"],
    }


def _publish(io, staging: Path, sample_id: str, version: str, task: dict) -> str:
    """Publish a whole staged version (the driver must still be there): one rename into a local
    dataset, an upload to an object store."""
    parent = task.get("parent_pid")
    if (
        parent is not None
        and task.get("executor") == "local"
        and os.getpid() != parent
        and os.getppid() != parent
    ):
        raise SystemExit("driver is gone")
    return io.publish(staging, sample_id, version)


def build_sample(task: dict) -> dict:
    """Build one sample (runs in a worker): write its files and journal row; return the row.

    Never raises for a bad sample: failures become rows with ``status = 'failed'``.
    """
    import torch

    from mkdata.io.exr import write_exr
    from mkdata.steps.decompose import (
        decompose,
        decomposition_metrics,
        json_safe,
        lighting_record,
        material_layers,
        table1_rows,
        table1_textures,
    )
    from mkdata.steps.extract import extract_albedo, made_up_layers
    from mkdata.steps.unwrap import geometry_record

    start = time.perf_counter()
    sample = task["sample"]
    io = dataset_io(task["dataset"])
    row = sample_row_base(sample, task)
    row["worker"] = f"{socket.gethostname()}:{os.getpid()}"
    version = f"{task['build_hash'][:10]}-{time.time_ns():x}"
    staging = io.staging(sample["id"], version)
    try:
        state = _worker_state(task["setup"], task["device"])
        config = state["config"]
        t0 = time.perf_counter()
        unwrapped = _unwrap(task, state)
        row["seconds_unwrap"] = time.perf_counter() - t0
        decomposition = decompose(unwrapped, config, prior=state["setup"].prior)
        for stage in ("coarse", "completion", "refine"):
            row[f"seconds_{stage}"] = float(decomposition.seconds.get(stage, 0.0))
        t0 = time.perf_counter()
        refined = decomposition.refined
        made = extract_albedo(
            refined.albedo,
            unwrapped.raster,
            _extractor(state, task["extractor"], task["device"]),
            visibility=unwrapped.texture.visibility,
        )
        row["seconds_extract"] = time.perf_counter() - t0

        t0 = time.perf_counter()
        layers = {**material_layers(decomposition), **made_up_layers(made)}
        staging.mkdir(parents=True, exist_ok=True)
        write_exr(
            staging / "materials.exr",
            layers,
            kind="materials",
            attributes=_exr_attributes(task, unwrapped, config),
        )
        # the Table 1 rows and the thumbnails' render of the final texture in one render-back
        final = final_texture(made, refined.diffuse_shading, refined.specular)
        table1, images = table1_rows(
            table1_textures(decomposition, {"final": final}), unwrapped, keep=("final",)
        )
        thumbs = write_thumbnails(
            staging / "thumbs",
            unwrapped,
            refined.albedo,
            refined.diffuse_shading,
            refined.specular,
            made,
            render=images["final"],
        )
        lighting = lighting_record(decomposition)
        write_json_atomic(staging / "lighting.json", lighting)
        metrics = decomposition_metrics(decomposition, table1=table1)
        write_json_atomic(staging / "metrics.json", json_safe(metrics))
        write_json_atomic(
            staging / "geometry.json",
            {**geometry_record(unwrapped), "subdivision": config.subdivision},
        )
        row["seconds_write"] = time.perf_counter() - t0
        records = staged_records(staging, f"samples/{sample['id']}/{version}")
        rel = Path(_publish(io, staging, sample["id"], version, task))
        row["files"] = records

        raster = unwrapped.raster
        skin = raster.masks["skin"]
        observed = (unwrapped.texture.visibility > 0.5) & raster.covered
        table1 = metrics["image_table1_srgb"]
        geometry = unwrapped.geometry
        pose = geometry.pose.to_dict()
        row.update(
            {
                "status": "ok",
                "error": None,
                "image_width": unwrapped.image.width,
                "image_height": unwrapped.image.height,
                "image_bit_depth": unwrapped.image.bit_depth,
                "colour_profile": unwrapped.image.colour_profile,
                "face_box": [float(v) for v in geometry.box],
                "detection_score": None if np.isnan(geometry.score) else float(geometry.score),
                "faces_found": int(geometry.faces_found),
                "pose_yaw_deg": float(pose["yaw_deg"]),
                "pose_pitch_deg": float(pose["pitch_deg"]),
                "pose_roll_deg": float(pose["roll_deg"]),
                "observed_fraction": metrics["uv"]["observed_fraction"],
                "observed_skin_fraction": float(
                    (observed & skin).float().sum() / skin.float().sum()
                ),
                "sh": [float(v) for v in np.asarray(lighting["sh_refined"]).reshape(-1)],
                "light_direction": [float(v) for v in lighting["light_direction_refined"]],
                "recon_rmse": table1["refined"]["rmse"],
                "recon_ssim": table1["refined"]["ssim"],
                "coarse_rmse": table1["coarse"]["rmse"],
                "uv_rmse_skin": metrics["uv"]["refined_vs_observed_rmse_skin"],
                **_makeup_columns(made, raster),
                "uv_layout": unwrapped.layout.name,
                "uv_size": int(raster.size),
                "exr_path": (rel / "materials.exr").as_posix(),
                "thumbnails": [(rel / "thumbs" / f"{n}.png").as_posix() for n in thumbs],
            }
        )
    except MkdataError as error:
        row.update(
            status="failed", error=error.reason if error.path else str(error), failure="input"
        )
    except (SystemExit, KeyboardInterrupt):
        io.discard(staging)
        raise
    except (
        OSError,
        MemoryError,
    ) as error:  # disk full, out of memory, I/O: the machine, not the portrait
        reason = getattr(error, "strerror", None) or str(error) or type(error).__name__
        row.update(
            status="failed", error=f"{type(error).__name__}: {reason}", failure="environment"
        )
    except Exception as error:  # noqa: BLE001 - one bad sample must not stop a build
        row.update(
            status="failed",
            error=f"internal error: {type(error).__name__}: {error}",
            failure="internal",
        )
    finally:
        io.discard(staging)
        if torch.cuda.is_available() and str(task["device"]).startswith("cuda"):
            torch.cuda.empty_cache()
    row["seconds_total"] = time.perf_counter() - start
    row["built_at"] = now_utc()
    write_journal_row(io, row)
    return row


def reextract_sample(task: dict) -> dict:
    """Run another extractor on a built sample (runs in a worker); return its new row.

    The decomposition is not redone: the refined albedo, shading and specular come from the
    sample's EXR; only step 0 is redone (deterministic, about 0.1 s at 256) to render the result
    over
    the portrait. The sample gets a new version (EXR with the makeup layers replaced, thumbnails,
    the ``final`` Table 1 row of metrics.json) and its row the new extractor. Never raises for a bad
    sample: on failure the sample keeps its old version and row, and the returned row carries
    ``reextract_error``.
    """
    import tempfile

    import torch

    from mkdata.io.exr import read_exr, write_exr
    from mkdata.steps.decompose import json_safe, table1_rows
    from mkdata.steps.extract import extract_albedo, made_up_layers

    old = task["row"]
    sample = task["sample"]
    io = dataset_io(task["dataset"])
    version = f"{task['build_hash'][:10]}-{time.time_ns():x}"
    staging = io.staging(sample["id"], version)
    scratch = Path(tempfile.mkdtemp(prefix="mkdata-reextract-"))
    old_folder = str(Path(old["exr_path"]).parent.as_posix())
    try:
        state = _worker_state(task["setup"], task["device"])
        current = io.fetch(old["exr_path"], scratch)
        exr = read_exr(current)
        chw = lambda name: torch.from_numpy(exr.layer(name)).permute(2, 0, 1).contiguous()  # noqa: E731
        albedo, shading, specular = chw("albedo"), chw("diffuse_shading"), chw("specular")
        unwrapped = _unwrap(task, state)
        if unwrapped.raster.size != albedo.shape[-1]:
            raise MkdataError(
                f"the EXR is {albedo.shape[-1]} texels wide, the pipeline {unwrapped.raster.size}",
                current,
            )
        t0 = time.perf_counter()
        made = extract_albedo(
            albedo,
            unwrapped.raster,
            _extractor(state, task["extractor"], task["device"]),
            visibility=unwrapped.texture.visibility,
        )
        seconds_extract = time.perf_counter() - t0

        staging.mkdir(parents=True, exist_ok=True)
        attributes = {
            **exr.provenance(),
            "mkdata:extractor": task["extractor_id"],
            "mkdata:extraction_revision": task["extraction_revision"],
        }
        write_exr(
            staging / "materials.exr",
            {**exr.layers, **made_up_layers(made)},
            kind="materials",
            attributes=attributes,
        )
        final, images = table1_rows(
            {"final": final_texture(made, shading, specular)}, unwrapped, keep=("final",)
        )
        thumbs = write_thumbnails(
            staging / "thumbs",
            unwrapped,
            albedo,
            shading,
            specular,
            made,
            render=images["final"],
        )
        for name in ("lighting.json", "geometry.json"):
            shutil.copyfile(io.fetch(f"{old_folder}/{name}", scratch), staging / name)
        metrics = json.loads(io.fetch(f"{old_folder}/metrics.json", scratch).read_text())
        metrics["image_table1_srgb"]["final"] = final["final"]
        write_json_atomic(staging / "metrics.json", json_safe(metrics))
        records = staged_records(staging, f"samples/{sample['id']}/{version}")
        rel = Path(_publish(io, staging, sample["id"], version, task))
        row = {
            **old,
            **_makeup_columns(made, unwrapped.raster),
            "extractor": task["extractor_id"],
            "extraction_revision": task["extraction_revision"],
            "files": records,
            "seconds_extract": seconds_extract,
            "exr_path": (rel / "materials.exr").as_posix(),
            "thumbnails": [(rel / "thumbs" / f"{n}.png").as_posix() for n in thumbs],
            "mkdata_version": __version__,
            "git_commit": task["git_commit"],
            "worker": f"{socket.gethostname()}:{os.getpid()}",
            "built_at": now_utc(),
        }
        io.write_row(row)
        return row
    except (SystemExit, KeyboardInterrupt):
        raise
    except Exception as error:  # noqa: BLE001 - one bad sample must not stop a build
        reason = (
            str(error) if isinstance(error, MkdataError) else f"{type(error).__name__}: {error}"
        )
        return {
            **old,
            "reextract_error": f"re-extraction with {task['extractor_id']} failed ({reason}); "
            f"the sample keeps {old['extractor']}",
        }
    finally:
        io.discard(staging)
        shutil.rmtree(scratch, ignore_errors=True)
        if torch.cuda.is_available() and str(task["device"]).startswith("cuda"):
            torch.cuda.empty_cache()


def sample_row_base(sample: dict, task: dict) -> dict:
    """The columns of a row that come from the ingest and the build settings."""
    return {
        "id": sample["id"],
        "source_path": sample["source_path"],
        "duplicate_paths": list(sample["duplicate_paths"]),
        "label": sample["label"],
        "split": sample["split"],
        "status": "skipped",
        "error": None,
        "mask_path": sample["mask_path"],
        "mask_labels": sample["mask_labels"],
        "file_bytes": int(sample["file_bytes"]),
        "input_sha256": sample["input_sha256"],
        "uv_layout": task["uv_layout"],
        "uv_size": int(task["uv_size"]),
        "colorspace": LINEAR_COLORSPACE,
        "pipeline": task["pipeline_name"],
        "config_hash": task["config_hash"],
        "build_hash": task["build_hash"],
        "extractor": task["extractor_id"],
        "extraction_revision": task.get("extraction_revision"),
        "mkdata_version": __version__,
        "git_commit": task["git_commit"],
        "dependencies": json.dumps(task["dependencies"], sort_keys=True),
        "device": str(task["device"]),
        "worker": "",
    }
