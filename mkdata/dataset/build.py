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

import datetime as _dt
import fcntl
import hashlib
import json
import os
import platform
import shutil
import socket
import subprocess
import time
import uuid
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from mkdata import __version__
from mkdata.color import LINEAR_COLORSPACE
from mkdata.dataset.bare_subspaces import (
    COMPONENTS as BARE_COMPONENTS, DATASET_SPEC, FLIP as BARE_FLIP, FOLDS as BARE_FOLDS, MIN_FACES as BARE_MIN_FACES,
    MODELS_DIR, Assignment, current_full, model_file, plan_subspaces, remove_unused_models,
)
from mkdata.dataset.catalog import CATALOG_SCHEMA_FILE, commit_catalog, write_json_atomic
from mkdata.dataset.ingest import Ingest, scan_source, sha256_file
from mkdata.errors import ConfigError, MkdataError

DATASET_SCHEMA = "mkdata-dataset-v1"
THUMBNAILS = ("input", "uv", "albedo", "bare", "makeup_blend", "alpha", "shading", "specular", "render")
THUMB_SIZE = 128


class DatasetLockedError(MkdataError):
    """Another build holds the dataset."""


class DatasetMismatchError(MkdataError):
    """The dataset was built from another source or in another UV space."""


# ----------------------------------------------------------------------------------- provenance

def git_commit() -> str | None:
    """The commit of the mkdata checkout this runs from (``+dirty`` with local changes), or None."""
    root = Path(__file__).resolve().parents[2]
    if not (root / ".git").exists():
        return None
    try:
        head = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True, timeout=10)
        if head.returncode != 0:
            return None
        dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, timeout=10)
        return head.stdout.strip() + ("+dirty" if dirty.stdout.strip() else "")
    except (OSError, subprocess.SubprocessError):
        return None


def dependency_versions() -> dict:
    from importlib.metadata import PackageNotFoundError, version

    out = {"python": platform.python_version()}
    for name in ("torch", "numpy", "mediapipe", "OpenImageIO", "pandas", "pyarrow", "scikit-learn"):
        try:
            out[name] = version(name)
        except PackageNotFoundError:
            out[name] = None
    return out


def extractor_identity(spec: str) -> str:
    """What the build records of an extractor: ``prior``, or a file's name and content hash
    (``prior:NAME:HASH`` for a bare-skin model, ``NAME:HASH`` for a checkpoint); ``prior:dataset``
    (the dataset's own subspaces) stays as it is, its rows record which subspace they got."""
    if spec in ("prior", DATASET_SPEC):
        return spec
    prefix, file = ("prior:", spec.removeprefix("prior:")) if spec.startswith("prior:") else ("", spec)
    path = Path(file)
    if not path.is_file():
        raise ConfigError("no such bare-skin model" if prefix else "no such extractor checkpoint", path)
    digest = hashlib.sha256(path.read_bytes()).hexdigest()[:16]
    return f"{prefix}{path.name}:{digest}"


def build_hash(config, uv_layout: str) -> str:
    """What a sample's decomposition depends on besides its input: the resolved config, the UV
    layout and the versions of the file schemas. The extractor is not in it: a sample whose
    extractor changed is only re-extracted (:func:`reextract_sample`), not decomposed again."""
    payload = json.dumps({"config": config.resolved(), "uv_layout": uv_layout, "stage": "decomposition",
                          "exr": "exr-v1", "catalog": CATALOG_SCHEMA_FILE}, sort_keys=True, default=str)
    return hashlib.sha256(payload.encode()).hexdigest()[:16]


# ------------------------------------------------------------------------------ one sample (worker)

_CACHE: dict = {}


def _worker_state(pipeline: str, device: str, uv_layout: str, flame_dir: str | None = None):
    """The config, layout and detector of a worker, made once (and its extractors, by spec)."""
    key = (pipeline, device, uv_layout, flame_dir)
    if key not in _CACHE:
        from mkdata.config import load_pipeline
        from mkdata.geometry.mediapipe_backend import MediaPipeFaceMesh
        from mkdata.uv.layout import load_layout

        for old in _CACHE.values():
            old["detector"].close()
        _CACHE.clear()
        config = load_pipeline(pipeline)
        options = dict(min_face_px=config.detect.min_face_px, max_faces=config.detect.max_faces,
                       max_outside=config.detect.max_outside)
        if flame_dir:
            from mkdata.geometry.flame.backend import FlameBackend, cached_flame

            layout = cached_flame(flame_dir)[1]
            detector = FlameBackend(flame_dir, **options)
        else:
            layout = load_layout(uv_layout)
            detector = MediaPipeFaceMesh(canonical_vertices=layout.vertices, triangles=layout.triangles, **options)
        _CACHE[key] = {"config": config, "layout": layout, "detector": detector, "extractors": {}, "raster": None}
    return _CACHE[key]


def _extractor(state: dict, spec: str, device: str):
    from mkdata.steps.extract import load_extractor

    if spec not in state["extractors"]:
        state["extractors"][spec] = load_extractor(spec, device=device)
    return state["extractors"][spec]


def _unwrap(task: dict, state: dict):
    """Step 0 of a task's sample (deterministic: a re-extraction redoes it to render the result)."""
    from mkdata.steps.unwrap import unwrap_portrait

    sample = task["sample"]
    mask = Path(task["source"]) / sample["mask_path"] if sample["mask_path"] else None
    unwrapped = unwrap_portrait(Path(task["source"]) / sample["source_path"], config=state["config"],
                                detector=state["detector"], layout=state["layout"], raster=state["raster"],
                                mask_path=mask, labels=sample["mask_labels"] or "celebamask19",
                                device=task["device"])
    state["raster"] = unwrapped.raster
    return unwrapped


def _thumb(array: np.ndarray, size: int = THUMB_SIZE) -> np.ndarray:
    from PIL import Image

    a = np.asarray(array, dtype=np.float32)
    h, w = a.shape[:2]
    scale = size / max(h, w)
    if scale >= 1:
        return a
    out = []
    for c in range(a.shape[2]):
        img = Image.fromarray(a[..., c], mode="F").resize((max(1, round(w * scale)), max(1, round(h * scale))), Image.Resampling.BOX)
        out.append(np.asarray(img))
    return np.stack(out, axis=2)


def final_texture(made, diffuse_shading, specular):
    """The texture of bare skin + makeup under the refined shading, plus specular, in [0, 1]."""
    return (made.albedo * diffuse_shading + specular).clamp(0, 1)


def write_thumbnails(folder: Path, unwrapped, albedo, diffuse_shading, specular, made) -> list[str]:
    """The sRGB PNG thumbnails of one sample (see :data:`THUMBNAILS`) from its step-0 result, the
    refined (3, N, N) albedo, diffuse shading and (1, N, N) specular, and the extractor's result."""
    from mkdata.io.images import save_png_data, save_png_srgb
    from mkdata.io.sheets import over_checker
    from mkdata.render.render_back import render_back
    from mkdata.steps.unwrap import to_hwc

    u, m = unwrapped, made
    face = to_hwc(u.raster.covered.float())
    render = render_back(final_texture(m, diffuse_shading, specular), u.view, u.image_tensor()).image
    maps = {
        "input": u.image.linear,
        "uv": over_checker(to_hwc(u.texture.observed), to_hwc(u.texture.visibility) > 0),
        "albedo": over_checker(to_hwc(albedo), face),
        "bare": over_checker(to_hwc(m.bare), face),
        "makeup_blend": over_checker(to_hwc(m.makeup_blend), face),
        "shading": over_checker(to_hwc(diffuse_shading) * 0.5, face),
        "specular": over_checker(np.repeat(to_hwc(specular), 3, axis=2) * 4, face),
        "render": to_hwc(render),
    }
    folder.mkdir(parents=True, exist_ok=True)
    names = []
    for name in THUMBNAILS:
        path = folder / f"{name}.png"
        if name == "alpha":
            save_png_data(path, _thumb(to_hwc(m.alpha))[..., 0])
        else:
            save_png_srgb(path, np.clip(_thumb(maps[name]), 0, 1))
        names.append(name)
    return names


def _set_parent_death_signal() -> None:
    """Linux: die with the driver (so no orphan writes into a dataset after a kill -9)."""
    try:
        import ctypes
        import signal

        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        libc.prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def _worker_setup(threads: int) -> None:
    """What every build worker, local or Ray, does before its first task: a fixed number of torch
    threads and freed memory kept for reuse (:mod:`mkdata.runtime`)."""
    import torch

    from mkdata.runtime import keep_freed_memory

    torch.set_num_threads(max(1, threads))
    keep_freed_memory()


def worker_init(threads: int = 1, driver_pid: int | None = None) -> None:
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


def _now() -> str:
    return _dt.datetime.now(_dt.timezone.utc).isoformat()


def _makeup_columns(made, raster) -> dict:
    """The catalog's summary of a sample's extraction: 1 - A over the UV skin."""
    one_minus_a = (1 - made.alpha[0])[raster.masks["skin"]]
    return {"makeup_coverage": float((one_minus_a > 0.1).float().mean()),
            "mean_alpha": float(1 - one_minus_a.mean()), "mean_makeup": float(one_minus_a.mean())}


def _exr_attributes(task: dict, unwrapped, config) -> dict:
    sample = task["sample"]
    return {"mkdata:uv_layout": unwrapped.layout.name, "mkdata:source": sample["source_path"],
            "mkdata:pipeline": config.name, "mkdata:config_hash": config.config_hash,
            "mkdata:extractor": task["extractor_id"], "mkdata:sample_id": sample["id"],
            "mkdata:build_hash": task["build_hash"]}


def _publish(staging: Path, sample_dir: Path, version: str, task: dict) -> Path:
    """Rename a whole staging folder to its version (the driver must still be there)."""
    parent = task.get("parent_pid")
    if parent is not None and task.get("executor") == "local" and os.getpid() != parent and os.getppid() != parent:
        raise SystemExit("driver is gone")
    os.replace(staging, sample_dir / version)
    return Path("samples") / sample_dir.name / version


def build_sample(task: dict) -> dict:
    """Build one sample (runs in a worker): write its files and journal row; return the row.

    Never raises for a bad sample: failures become rows with ``status = 'failed'``.
    """
    from mkdata.io.exr import write_exr
    from mkdata.steps.decompose import json_safe, decompose, decomposition_metrics, lighting_record, material_layers
    from mkdata.steps.unwrap import geometry_record
    from mkdata.steps.extract import extract_albedo, made_up_layers

    import torch

    start = time.perf_counter()
    sample = task["sample"]
    dataset = Path(task["dataset"])
    row = sample_row_base(sample, task)
    row["worker"] = f"{socket.gethostname()}:{os.getpid()}"
    sample_dir = dataset / "samples" / sample["id"]
    version = f"{task['build_hash'][:10]}-{time.time_ns():x}"
    staging = sample_dir / f".tmp-{version}"
    try:
        state = _worker_state(task["pipeline"], task["device"], task["uv_layout"], task.get("flame_dir"))
        config = state["config"]
        t0 = time.perf_counter()
        unwrapped = _unwrap(task, state)
        row["seconds_unwrap"] = time.perf_counter() - t0
        decomposition = decompose(unwrapped, config)
        for stage in ("coarse", "completion", "refine"):
            row[f"seconds_{stage}"] = float(decomposition.seconds.get(stage, 0.0))
        t0 = time.perf_counter()
        refined = decomposition.refined
        made = extract_albedo(refined.albedo, unwrapped.raster, _extractor(state, task["extractor"], task["device"]),
                              visibility=unwrapped.texture.visibility)
        row["seconds_extract"] = time.perf_counter() - t0

        t0 = time.perf_counter()
        layers = {**material_layers(decomposition), **made_up_layers(made)}
        staging.mkdir(parents=True, exist_ok=True)
        write_exr(staging / "materials.exr", layers, kind="materials", attributes=_exr_attributes(task, unwrapped, config))
        thumbs = write_thumbnails(staging / "thumbs", unwrapped, refined.albedo, refined.diffuse_shading, refined.specular, made)
        lighting = lighting_record(decomposition)
        write_json_atomic(staging / "lighting.json", lighting)
        metrics = decomposition_metrics(decomposition, {"final": final_texture(made, refined.diffuse_shading, refined.specular)})
        write_json_atomic(staging / "metrics.json", json_safe(metrics))
        write_json_atomic(staging / "geometry.json", {**geometry_record(unwrapped), "subdivision": config.subdivision})
        row["seconds_write"] = time.perf_counter() - t0
        rel = _publish(staging, sample_dir, version, task)
        row["files"] = file_records(dataset, dataset / rel)

        raster = unwrapped.raster
        skin = raster.masks["skin"]
        observed = (unwrapped.texture.visibility > 0.5) & raster.covered
        table1 = metrics["image_table1_srgb"]
        geometry = unwrapped.geometry
        pose = geometry.pose.to_dict()
        row.update({
            "status": "ok", "error": None,
            "image_width": unwrapped.image.width, "image_height": unwrapped.image.height,
            "image_bit_depth": unwrapped.image.bit_depth,
            "face_box": [float(v) for v in geometry.box],
            "detection_score": None if np.isnan(geometry.score) else float(geometry.score),
            "faces_found": int(geometry.faces_found),
            "pose_yaw_deg": float(pose["yaw_deg"]), "pose_pitch_deg": float(pose["pitch_deg"]),
            "pose_roll_deg": float(pose["roll_deg"]),
            "observed_fraction": metrics["uv"]["observed_fraction"],
            "observed_skin_fraction": float((observed & skin).float().sum() / skin.float().sum()),
            "sh": [float(v) for v in np.asarray(lighting["sh_refined"]).reshape(-1)],
            "light_direction": [float(v) for v in lighting["light_direction_refined"]],
            "recon_rmse": table1["refined"]["rmse"], "recon_ssim": table1["refined"]["ssim"],
            "coarse_rmse": table1["coarse"]["rmse"],
            "uv_rmse_skin": metrics["uv"]["refined_vs_observed_rmse_skin"],
            **_makeup_columns(made, raster),
            "uv_layout": unwrapped.layout.name, "uv_size": int(raster.size),
            "exr_path": (rel / "materials.exr").as_posix(),
            "thumbnails": [(rel / "thumbs" / f"{n}.png").as_posix() for n in thumbs],
        })
    except MkdataError as error:
        row.update(status="failed", error=error.reason if error.path else str(error), failure="input")
    except (SystemExit, KeyboardInterrupt):
        shutil.rmtree(staging, ignore_errors=True)
        raise
    except (OSError, MemoryError) as error:  # disk full, out of memory, I/O: the machine, not the portrait
        reason = getattr(error, "strerror", None) or str(error) or type(error).__name__
        row.update(status="failed", error=f"{type(error).__name__}: {reason}", failure="environment")
    except Exception as error:  # noqa: BLE001 - one bad sample must not stop a build
        row.update(status="failed", error=f"internal error: {type(error).__name__}: {error}", failure="internal")
    finally:
        shutil.rmtree(staging, ignore_errors=True)
        if torch.cuda.is_available() and str(task["device"]).startswith("cuda"):
            torch.cuda.empty_cache()
    row["seconds_total"] = time.perf_counter() - start
    row["built_at"] = _now()
    _journal(dataset, row)
    return row


def _journal(dataset: Path, row: dict) -> None:
    """Write a sample's journal row; a full disk loses the row (the driver still gets it, and the
    next build retries the sample), never the build."""
    try:
        write_json_atomic(dataset / "rows" / f"{row['id']}.json", row)
    except OSError as error:
        if row.get("status") == "ok":
            row.update(status="failed", error=f"cannot write the journal row ({error.strerror or error})",
                       failure="environment")


def file_records(dataset: Path, folder: Path) -> dict:
    """``{path relative to the dataset: [size, sha256]}`` of every file of a published version."""
    return {path.relative_to(dataset).as_posix(): [path.stat().st_size, sha256_file(path)]
            for path in sorted(p for p in folder.rglob("*") if p.is_file())}


def verify_row(dataset: Path, row: dict, *, hashes: bool = False) -> str | None:
    """Why the files of an ok row do not match what its journal recorded (None: they do). Sizes
    always; sha256 too with ``hashes``. Rows written before records existed check existence."""
    records = row.get("files")
    if not records:
        return None if (dataset / str(row.get("exr_path"))).is_file() else "materials.exr is missing"
    for rel, (size, sha) in records.items():
        path = dataset / rel
        try:
            actual = path.stat().st_size
        except OSError:
            return f"{rel} is missing"
        if actual != size:
            return f"{rel} is {actual} bytes, the journal recorded {size}"
        if hashes and sha256_file(path) != sha:
            return f"{rel} does not match its recorded sha256"
    return None


def reextract_sample(task: dict) -> dict:
    """Run another extractor on a built sample (runs in a worker); return its new row.

    The decomposition is not redone: the refined albedo, shading and specular come from the
    sample's EXR; only step 0 is redone (deterministic, about 0.1 s at 256) to render the result over
    the portrait. The sample gets a new version (EXR with the makeup layers replaced, thumbnails,
    the ``final`` Table 1 row of metrics.json) and its row the new extractor. Never raises for a bad
    sample: on failure the sample keeps its old version and row, and the returned row carries
    ``reextract_error``.
    """
    import torch

    from mkdata.io.exr import read_exr, write_exr
    from mkdata.steps.decompose import json_safe, table1_row
    from mkdata.steps.extract import extract_albedo, made_up_layers

    old = task["row"]
    sample = task["sample"]
    dataset = Path(task["dataset"])
    sample_dir = dataset / "samples" / sample["id"]
    version = f"{task['build_hash'][:10]}-{time.time_ns():x}"
    staging = sample_dir / f".tmp-{version}"
    current = dataset / old["exr_path"]
    try:
        state = _worker_state(task["pipeline"], task["device"], task["uv_layout"], task.get("flame_dir"))
        exr = read_exr(current)
        chw = lambda name: torch.from_numpy(exr.layer(name)).permute(2, 0, 1).contiguous()  # noqa: E731
        albedo, shading, specular = chw("albedo"), chw("diffuse_shading"), chw("specular")
        unwrapped = _unwrap(task, state)
        if unwrapped.raster.size != albedo.shape[-1]:
            raise MkdataError(f"the EXR is {albedo.shape[-1]} texels wide, the pipeline {unwrapped.raster.size}", current)
        t0 = time.perf_counter()
        made = extract_albedo(albedo, unwrapped.raster, _extractor(state, task["extractor"], task["device"]),
                              visibility=unwrapped.texture.visibility)
        seconds_extract = time.perf_counter() - t0

        staging.mkdir(parents=True, exist_ok=True)
        attributes = {**exr.provenance(), "mkdata:extractor": task["extractor_id"]}
        write_exr(staging / "materials.exr", {**exr.layers, **made_up_layers(made)}, kind="materials", attributes=attributes)
        thumbs = write_thumbnails(staging / "thumbs", unwrapped, albedo, shading, specular, made)
        for name in ("lighting.json", "geometry.json"):
            shutil.copyfile(current.parent / name, staging / name)
        metrics = json.loads((current.parent / "metrics.json").read_text())
        metrics["image_table1_srgb"]["final"] = table1_row(final_texture(made, shading, specular), unwrapped)
        write_json_atomic(staging / "metrics.json", json_safe(metrics))
        rel = _publish(staging, sample_dir, version, task)
        row = {**old, **_makeup_columns(made, unwrapped.raster), "extractor": task["extractor_id"],
               "files": file_records(dataset, dataset / rel),
               "seconds_extract": seconds_extract, "exr_path": (rel / "materials.exr").as_posix(),
               "thumbnails": [(rel / "thumbs" / f"{n}.png").as_posix() for n in thumbs],
               "mkdata_version": __version__, "git_commit": task["git_commit"],
               "worker": f"{socket.gethostname()}:{os.getpid()}", "built_at": _now()}
        write_json_atomic(dataset / "rows" / f"{sample['id']}.json", row)
        return row
    except (SystemExit, KeyboardInterrupt):
        raise
    except Exception as error:  # noqa: BLE001 - one bad sample must not stop a build
        reason = str(error) if isinstance(error, MkdataError) else f"{type(error).__name__}: {error}"
        return {**old, "reextract_error": f"re-extraction with {task['extractor_id']} failed ({reason}); "
                                          f"the sample keeps {old['extractor']}"}
    finally:
        shutil.rmtree(staging, ignore_errors=True)
        if torch.cuda.is_available() and str(task["device"]).startswith("cuda"):
            torch.cuda.empty_cache()


def sample_row_base(sample: dict, task: dict) -> dict:
    """The columns of a row that come from the ingest and the build settings."""
    return {
        "id": sample["id"], "source_path": sample["source_path"],
        "duplicate_paths": list(sample["duplicate_paths"]), "label": sample["label"], "split": sample["split"],
        "status": "skipped", "error": None, "mask_path": sample["mask_path"], "mask_labels": sample["mask_labels"],
        "file_bytes": int(sample["file_bytes"]), "input_sha256": sample["input_sha256"],
        "uv_layout": task["uv_layout"], "uv_size": int(task["uv_size"]), "colorspace": LINEAR_COLORSPACE,
        "pipeline": task["pipeline_name"], "config_hash": task["config_hash"], "build_hash": task["build_hash"],
        "extractor": task["extractor_id"], "mkdata_version": __version__, "git_commit": task["git_commit"],
        "dependencies": json.dumps(task["dependencies"], sort_keys=True), "device": str(task["device"]),
        "worker": "",
    }


# ------------------------------------------------------------------------------------- executors

#: keys of a journal row that are not catalog columns: the files' sizes and hashes, and whether a
#: failure was the input's or the machine's
JOURNAL_ONLY = ("files", "failure")
#: a sample whose worker died this many times (killed, out of memory) is marked failed
MAX_WORKER_DEATHS = 3


def _died_row(task: dict, deaths: int) -> dict:
    row = sample_row_base(task["sample"], task)
    row.update(status="failed", failure="environment", built_at=_now(),
               error=f"the worker building it died {deaths} times (killed, or out of memory)")
    _journal(Path(task["dataset"]), row)
    return row


def run_local(tasks: list[dict], workers: int, function: Callable[[dict], dict] | None = None,
              max_deaths: int = MAX_WORKER_DEATHS) -> Iterator[dict]:
    """Rows of ``tasks`` run through ``function`` (default :func:`build_sample`) in ``workers``
    processes (0: in this process), as they finish.

    A worker that dies (``kill -9``, the kernel's OOM killer) breaks the process pool: the pool is
    started again and the samples that were running are submitted again; one that was running at
    ``max_deaths`` deaths is returned as a failed row. At most ``workers`` samples run at a time,
    so a death is charged only to the samples that were running.
    """
    function = function or build_sample
    if workers <= 0:
        for task in tasks:
            yield function(task)
        return
    import multiprocessing as mp
    from collections import deque
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
    from concurrent.futures.process import BrokenProcessPool

    queue = deque(tasks)
    deaths: dict[int, int] = {}
    while queue:
        pool = ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn"),
                                   initializer=worker_init, initargs=(1, os.getpid()))
        running: dict = {}
        try:
            broken = False
            while (queue or running) and not broken:
                while queue and len(running) < workers:
                    try:
                        future = pool.submit(function, queue[0])
                    except BrokenProcessPool:  # a worker died since the last result
                        broken = True
                        break
                    running[future] = queue.popleft()
                if not running:
                    break
                done, _ = wait(running, return_when=FIRST_COMPLETED)
                for future in done:
                    task = running.pop(future)
                    try:
                        row = future.result()
                    except BrokenProcessPool:
                        broken = True
                        running[future] = task  # charged below with the others that were running
                        continue
                    yield row
            lost = list(running.values())
            running.clear()
            for task in reversed(lost):
                key = id(task)
                deaths[key] = deaths.get(key, 0) + 1
                if deaths[key] >= max_deaths:
                    yield _died_row(task, deaths[key])
                else:
                    queue.appendleft(task)
        except BaseException:
            for future in running:
                future.cancel()
            raise
        finally:
            pool.shutdown(wait=False, cancel_futures=True)


def _ray_call(function, task: dict) -> dict:
    _worker_setup(1)
    return function(task)


def run_ray(tasks: list[dict], workers: int, address: str | None, gpus_per_task: float = 0.0,
            function: Callable[[dict], dict] | None = None) -> Iterator[dict]:
    """Rows of ``tasks`` run through ``function`` (default :func:`build_sample`) as Ray core tasks
    (a local Ray instance when ``address`` is None)."""
    function = function or build_sample
    try:
        import ray
    except ImportError as exc:
        raise ConfigError("--executor ray needs the 'ray' package (pip install 'mkdata[ray]')") from exc
    started = False
    if not ray.is_initialized():
        options = dict(include_dashboard=False, log_to_driver=False, configure_logging=False)
        if address:
            ray.init(address=address, **options)
        else:
            ray.init(num_cpus=max(1, workers), object_store_memory=256 * 1024 * 1024, **options)
        started = True
    try:
        remote = ray.remote(num_cpus=1, num_gpus=gpus_per_task, max_retries=1)(_ray_call)
        pending = [remote.remote(function, task) for task in tasks]
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            yield ray.get(done[0])
    finally:
        if started:
            ray.shutdown()


# ---------------------------------------------------------------------------------------- driver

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
            raise MkdataError(f"cannot create the dataset lock ({exc.strerror or exc})", self.path) from None
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            handle.seek(0)
            holder = handle.read().strip() or "unknown"
            handle.close()
            raise DatasetLockedError(f"another mkdata build is running on this dataset ({holder}); wait for it or stop it",
                                     self.path.parent) from None
        try:
            handle.seek(0)
            handle.truncate()
            handle.write(f"pid {os.getpid()} on {socket.gethostname()} since {_now()}\n")
            handle.flush()
        except OSError as exc:
            fcntl.flock(handle, fcntl.LOCK_UN)
            handle.close()
            raise MkdataError(f"cannot write the dataset lock ({exc.strerror or exc}); nothing was changed", self.path) from None
        self.handle = handle
        return self

    def __exit__(self, *exc) -> None:
        if self.handle is not None:
            self.handle.truncate(0)
            fcntl.flock(self.handle, fcntl.LOCK_UN)
            self.handle.close()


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


def _clean_leftovers(dataset: Path) -> None:
    """Remove what a killed build left half-written (only called under the lock)."""
    for staging in (dataset / "samples").glob("*/.tmp-*"):
        shutil.rmtree(staging, ignore_errors=True)
    for tmp in list((dataset / "rows").glob(".*.tmp-*")) + list(dataset.glob(".*.tmp-*")):
        tmp.unlink(missing_ok=True)
    for link in dataset.glob(".catalog-link-*"):
        link.unlink(missing_ok=True)
    for tmp in (dataset / MODELS_DIR).glob(".*.tmp*"):
        tmp.unlink(missing_ok=True)


def _collect_garbage(dataset: Path, rows: dict[str, dict]) -> None:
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


def _read_manifest(dataset: Path) -> dict | None:
    path = dataset / "dataset.json"
    if not path.is_file():
        return None
    try:
        return json.loads(path.read_text())
    except ValueError as exc:
        raise DatasetMismatchError(f"dataset.json is not valid JSON ({exc})", path) from exc


def build_dataset(
    source: str | Path,
    dataset: str | Path,
    *,
    layout: str = "auto",
    pipeline: str = "preview",
    extractor: str = DATASET_SPEC,
    workers: int | None = None,
    executor: str = "local",
    ray_address: str | None = None,
    gpus_per_task: float = 0.0,
    limit: int | None = None,
    device: str = "cpu",
    force: bool = False,
    retry_failed: bool = False,
    verify: bool = False,
    uv_layout: str = "mp468-v1",
    flame_dir: str | Path | None = None,
    commit_every_s: float = 10.0,
    bare_min_faces: int = BARE_MIN_FACES,
    bare_components: int = BARE_COMPONENTS,
    bare_folds: int = BARE_FOLDS,
    bare_flip: bool = BARE_FLIP,
    on_ingest: Callable[[Ingest, int], None] | None = None,
    on_row: Callable[[dict], None] | None = None,
    on_reextract: Callable[[int], Callable[[dict], None]] | None = None,
) -> BuildSummary:
    """Build (or complete, or update) the dataset ``dataset`` from the images under ``source``.

    Two passes. The first decomposes (and extracts) the samples whose input hash or build hash
    changed (``force``: all; ``retry_failed``: also the failed ones; failures of the machine, a
    full disk, memory or a worker that died, are retried always; ``verify``: check the sha256 of
    every reused sample's files, not just their sizes). The second re-extracts, from
    their EXRs, the ok samples whose extractor is not the one asked for; with ``prior:dataset``
    (the default) that is the prior extractor with the bare-skin subspaces of the dataset's own
    non-makeup faces (:mod:`mkdata.dataset.bare_subspaces`; at least ``bare_min_faces`` of them,
    ``bare_components`` components, ``bare_folds`` folds; fewer: the plain prior). See the module docstring for the
    crash safety.

    Raises:
        DatasetLockedError: another build runs on ``dataset``.
        DatasetMismatchError: ``dataset`` was built from another source or in another UV space.
        ConfigError: a bad source, recipe, preset or executor.
    """
    from mkdata.config import load_pipeline

    if executor not in ("local", "ray"):
        raise ConfigError(f"--executor must be local or ray, got {executor!r}")
    if flame_dir is not None:
        from mkdata.geometry.flame.backend import cached_flame
        from mkdata.geometry.flame.layout import LAYOUT_NAME

        from mkdata.geometry.flame.backend import FLAME_DIR_ENV

        cached_flame(str(Path(flame_dir).resolve()))  # fail early on bad FLAME files
        flame_dir, uv_layout = str(Path(flame_dir).resolve()), LAYOUT_NAME
        os.environ[FLAME_DIR_ENV] = flame_dir  # workers and later steps find the layout
    started = time.perf_counter()
    source = Path(source)
    dataset = Path(dataset)
    workers = os.cpu_count() or 1 if workers is None else workers
    config = load_pipeline(pipeline)
    from mkdata.steps.extract import resolve_extractor_spec

    if extractor.startswith("prior:") and extractor != DATASET_SPEC and Path(extractor.removeprefix("prior:")).resolve() == dataset.resolve():
        raise ConfigError("--extractor prior:DATASET names the dataset being built: use prior:dataset", dataset)
    extractor = resolve_extractor_spec(extractor)  # prior:OTHER_DATASET -> its subspace file, fixed for this build
    extractor_id = extractor_identity(extractor)
    # the first pass of prior:dataset runs the plain prior: the subspaces need the decompositions
    first_pass = "prior" if extractor == DATASET_SPEC else extractor
    digest = build_hash(config, uv_layout)
    if dataset.exists() and not dataset.is_dir():
        raise ConfigError("dataset path exists and is not a folder", dataset)
    if dataset.is_dir() and any(dataset.iterdir()) and not (dataset / "dataset.json").exists() and not (dataset / ".lock").exists():
        raise DatasetMismatchError("folder is not empty and is not an mkdata dataset: refusing to write into it", dataset)

    with DatasetLock(dataset):
        manifest = _read_manifest(dataset)
        if manifest is not None:
            if manifest.get("source") and Path(manifest["source"]).resolve() != source.resolve():
                raise DatasetMismatchError(f"dataset was built from {manifest['source']}, not {source}: use another -o", dataset)
            if manifest.get("uv_layout") and manifest["uv_layout"] != uv_layout:
                raise DatasetMismatchError(f"dataset is in UV space {manifest['uv_layout']}, this build is in {uv_layout}: mixing UV spaces is refused", dataset)
        ingest = scan_source(source, layout)
        _clean_leftovers(dataset)
        (dataset / "rows").mkdir(exist_ok=True)
        (dataset / "samples").mkdir(exist_ok=True)
        journal = read_journal(dataset, verify=verify)

        common = {
            "dataset": str(dataset.resolve()), "source": str(source.resolve()), "pipeline": pipeline,
            "pipeline_name": config.name, "config_hash": config.config_hash, "build_hash": digest,
            "extractor": first_pass, "extractor_id": extractor_identity(first_pass), "device": device, "uv_layout": uv_layout,
            "uv_size": config.uv_size, "git_commit": git_commit(), "dependencies": dependency_versions(),
            "parent_pid": os.getpid(), "executor": executor, "flame_dir": flame_dir,
        }
        todo, reuse = [], {}
        for sample in ingest.samples:
            old = journal.get(sample.id)
            fresh = (old is not None and old.get("input_sha256") == sample.input_sha256
                     and old.get("build_hash") == digest and old.get("status") in ("ok", "failed")
                     and not (old.get("status") == "failed" and (retry_failed or old.get("failure") == "environment")))
            if fresh and not force:
                reuse[sample.id] = old
            else:
                todo.append(sample)
        if limit is not None:
            todo = todo[: max(0, limit)]
        tasks = [{**common, "sample": asdict(sample)} for sample in todo]
        full = current_full(dataset, (manifest or {}).get("bare_subspace")) if extractor == DATASET_SPEC else None
        if full is not None:
            # new makeup faces get the current full subspace now: no second extraction unless the
            # non-makeup faces change
            for task in tasks:
                if task["sample"]["label"] != "non-makeup":
                    task.update(extractor=full.spec, extractor_id=full.identity)
        if on_ingest is not None:
            on_ingest(ingest, len(tasks))

        # rows of an older config stay in the catalog (with their provenance) until rebuilt
        rows = {s.id: journal[s.id] for s in ingest.samples
                if s.id in journal and journal[s.id].get("input_sha256") == s.input_sha256}
        summary = BuildSummary(dataset=str(dataset), total=len(ingest.samples), reused=len(reuse))

        def commit() -> list[dict]:
            committed = _catalog_rows(ingest, rows, common)
            commit_catalog(dataset, committed)
            _write_manifest(dataset, ingest, config, {**common, "extractor_id": extractor_id}, committed, summary, started)
            return committed

        def built(row: dict) -> None:
            rows[row["id"]] = row
            summary.built += 1
            if on_row is not None:
                on_row(row)

        commit()
        try:
            _consume(_execute(tasks, executor, workers, ray_address, gpus_per_task), built, commit, commit_every_s)
        finally:
            # also on Ctrl-C: what was built is committed
            journal = read_journal(dataset)
            todo_ids = {s.id for s in todo}
            rows.update({k: v for k, v in journal.items() if k in todo_ids})
            committed = _catalog_rows(ingest, rows, common)
            summary.ok = sum(r["status"] == "ok" for r in committed)
            summary.failed = sum(r["status"] == "failed" for r in committed)
            summary.skipped = sum(r["status"] == "skipped" for r in committed)
            summary.failures = [{"id": r["id"], "source_path": r["source_path"], "error": r["error"]}
                                for r in committed if r["status"] == "failed"]
            summary.problems = ingest.counts()["problems"]
            summary.seconds = time.perf_counter() - started
            commit()
            _collect_garbage(dataset, {r["id"]: r for r in committed})

        # second pass: the extractor asked for, on every ok sample that has another one
        ids = {s.id: s for s in ingest.samples}
        ok_rows = [rows[i] for i in ids if i in rows and rows[i].get("status") == "ok" and rows[i].get("build_hash") == digest]
        if extractor == DATASET_SPEC:
            plan = plan_subspaces(dataset, ok_rows, components=bare_components, min_faces=bare_min_faces, folds=bare_folds,
                                  flip=bare_flip)
            summary.bare_subspace = plan.record
            wanted = plan.assignments
        else:
            plan, wanted = None, {r["id"]: Assignment(extractor, extractor_id) for r in ok_rows}
        redo = [r for r in ok_rows if r.get("extractor") != wanted[r["id"]].identity]
        tasks = [{**common, "sample": asdict(ids[r["id"]]), "row": r, "extractor": wanted[r["id"]].spec,
                  "extractor_id": wanted[r["id"]].identity} for r in redo]
        on_done = on_reextract(len(tasks)) if on_reextract is not None and tasks else None

        def reextracted(row: dict) -> None:
            if "reextract_error" in row:
                summary.reextract_failures.append({"id": row["id"], "source_path": row["source_path"],
                                                   "error": row.pop("reextract_error")})
            else:
                rows[row["id"]] = row
                summary.reextracted += 1
            if on_done is not None:
                on_done(row)

        try:
            if tasks:
                _consume(_execute(tasks, executor, workers, ray_address, gpus_per_task, reextract_sample),
                         reextracted, commit, commit_every_s)
        finally:
            journal = read_journal(dataset)
            rows.update({r["id"]: journal[r["id"]] for r in redo if r["id"] in journal})
            summary.seconds = time.perf_counter() - started
            committed = commit()
            _collect_garbage(dataset, {r["id"]: r for r in committed})
            in_use = {model_file(r.get("extractor", "")) for r in committed} - {None}
            remove_unused_models(dataset, in_use | set(plan.files if plan is not None else ()))
    return summary


def _execute(tasks: list[dict], executor: str, workers: int, ray_address: str | None, gpus_per_task: float,
             function: Callable[[dict], dict] | None = None) -> Iterator[dict]:
    if executor == "ray":
        return run_ray(tasks, workers, ray_address, gpus_per_task, function=function)
    return run_local(tasks, workers, function=function)


def _consume(results: Iterator[dict], handle: Callable[[dict], None], commit: Callable[[], None], every_s: float) -> None:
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


def _write_manifest(dataset: Path, ingest: Ingest, config, common: dict, rows: list[dict], summary: BuildSummary, started: float) -> None:
    old = _read_manifest(dataset) or {}
    status = {s: sum(r["status"] == s for r in rows) for s in ("ok", "failed", "skipped")}
    manifest = {
        "schema": DATASET_SCHEMA,
        "id": old.get("id", uuid.uuid4().hex),
        "catalog_schema": CATALOG_SCHEMA_FILE,
        "exr_schema": "exr-v1",
        "created": old.get("created", _now()),
        "updated": _now(),
        "source": common["source"],
        "recipe": ingest.recipe.to_dict(),
        "pipeline": config.name,
        "pipeline_source": config.source,
        "config": config.resolved(),
        "config_hash": common["config_hash"],
        "build_hash": common["build_hash"],
        "extractor": common["extractor_id"],
        "bare_subspace": summary.bare_subspace if summary.bare_subspace is not None else old.get("bare_subspace"),
        "uv_layout": common["uv_layout"],
        "uv_size": common["uv_size"],
        "colorspace": LINEAR_COLORSPACE,
        "mkdata_version": __version__,
        "git_commit": common["git_commit"],
        "counts": {**ingest.counts(), "status": status},
        "problems": [p.to_dict() for p in ingest.problems],
        "last_build": {"executor": common["executor"], "device": common["device"], "built": summary.built,
                       "reused": summary.reused, "seconds": time.perf_counter() - started},
    }
    write_json_atomic(dataset / "dataset.json", manifest)
