"""Dataset build throughput: images per hour, peak memory per worker, catalog overhead, reruns,
and the local-vs-Ray comparison of the catalog contents. The wall time includes the second pass
of the default extractor (bare-skin subspaces of the dataset's non-makeup faces, re-extraction).

Usage:
  python benchmarks/bench_build.py --sources ../shared/data/mt-sample ../shared/data/ladn-sample \
      --pipeline preview --workers 2 --executors local ray --out bench-results/build_preview.json
  python benchmarks/bench_build.py --sources ../shared/data/mt-sample --pipeline eg2023 --limit 8 \
      --executors local --out bench-results/build_eg2023.json
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd


def compare(a, b) -> dict:
    """Differences between two catalogs of the same source."""
    a, b = a.set_index("id").sort_index(), b.set_index("id").sort_index()
    same_ids = list(a.index) == list(b.index)
    out = {
        "same_ids": same_ids,
        "same_status": same_ids and bool((a["status"] == b["status"]).all()),
    }
    ok = a.index[(a["status"] == "ok")] if same_ids else []
    for column in ("recon_rmse", "recon_ssim", "mean_makeup", "observed_fraction"):
        if len(ok):
            out[f"max_abs_diff_{column}"] = float(
                np.nanmax(
                    np.abs(a.loc[ok, column].to_numpy(float) - b.loc[ok, column].to_numpy(float))
                )
            )
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sources", nargs="+", type=Path, required=True)
    parser.add_argument("--pipeline", default="preview")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--executors", nargs="+", default=["local"])
    parser.add_argument("--limit", type=int, default=None)
    parser.add_argument(
        "--keep", type=Path, default=None, help="keep the datasets under this folder"
    )
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()

    import torch

    from mkdata.dataset import build_dataset, read_catalog
    from mkdata.dataset.build import read_journal
    from mkdata.dataset.catalog import commit_catalog

    work = args.keep or Path(tempfile.mkdtemp(prefix="mkdata-bench-build-"))
    result = {
        "command": " ".join([Path(sys.executable).name, *sys.argv]),
        "pipeline": args.pipeline,
        "workers": args.workers,
        "machine": {
            "cpu_count": os.cpu_count(),
            "platform": platform.platform(),
            "torch": torch.__version__,
            "torch_threads_per_worker": 1,
        },
        "runs": [],
    }
    catalogs = {}
    for source in args.sources:
        for executor in args.executors:
            dataset = work / f"{source.name}-{executor}-{args.pipeline}"
            shutil.rmtree(dataset, ignore_errors=True)
            start = time.perf_counter()
            summary = build_dataset(
                source,
                dataset,
                pipeline=args.pipeline,
                workers=args.workers,
                executor=executor,
                limit=args.limit,
            )
            seconds = time.perf_counter() - start
            frame = read_catalog(dataset)
            catalogs[(source.name, executor)] = frame
            ok = frame[frame["status"] == "ok"]
            rerun_start = time.perf_counter()
            # a rerun that finds nothing to do (with --limit, 0 new samples: not the rest)
            rerun = build_dataset(
                source,
                dataset,
                pipeline=args.pipeline,
                workers=args.workers,
                executor="local",
                limit=0 if args.limit is not None else None,
            )
            rerun_s = time.perf_counter() - rerun_start
            rows = list(read_journal(dataset).values())
            commit_times = []
            for _ in range(5):
                t0 = time.perf_counter()
                commit_catalog(dataset, [dict(r) for r in catalog_rows(frame)])
                commit_times.append(time.perf_counter() - t0)
            built = summary.built
            run = {
                "source": str(source),
                "executor": executor,
                "samples": summary.total,
                "built": built,
                "ok": summary.ok,
                "failed": summary.failed,
                "failures": summary.failures,
                "wall_s": seconds,
                "images_per_hour": 3600 * built / seconds if seconds else None,
                "median_sample_s": float(ok["seconds_total"].median()) if len(ok) else None,
                "median_stage_s": {
                    s: float(ok[f"seconds_{s}"].median())
                    for s in ("unwrap", "coarse", "completion", "refine", "extract", "write")
                }
                if len(ok)
                else {},
                "median_recon_rmse": float(ok["recon_rmse"].median()) if len(ok) else None,
                "median_recon_ssim": float(ok["recon_ssim"].median()) if len(ok) else None,
                "reextracted": summary.reextracted,
                "bare_subspace": summary.bare_subspace,
                "rerun_s": rerun_s,
                "rerun_built": rerun.built,
                "rerun_reextracted": rerun.reextracted,
                "catalog_commit_median_s": statistics.median(commit_times),
                "catalog_commit_per_sample_ms": 1000
                * statistics.median(commit_times)
                / max(1, len(rows)),
            }
            if executor == "local":
                # the largest resident set of any worker process (Linux reports KiB)
                run["peak_worker_rss_mib"] = (
                    resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
                )
            result["runs"].append(run)
            print(json.dumps(run, indent=1, default=str))
        if {"local", "ray"} <= set(args.executors):
            result.setdefault("local_vs_ray", {})[source.name] = compare(
                catalogs[(source.name, "local")], catalogs[(source.name, "ray")]
            )
            print(source.name, result["local_vs_ray"][source.name])
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1, default=str))
    if args.keep is None:
        shutil.rmtree(work, ignore_errors=True)
    return 0


def run(*, repeats: int, device: str, timed, limit: int = 12) -> dict:
    """For benchmarks/run.py: preview builds of ``limit`` images with 1 and 2 local workers and
    with Ray (2 tasks), from ../shared/data/mt-sample when present, else the demo source."""
    from mkdata.dataset import build_dataset

    shared = Path(__file__).resolve().parents[2] / "shared" / "data" / "mt-sample"
    work = Path(tempfile.mkdtemp(prefix="mkdata-bench-build-"))
    if shared.is_dir():
        source = shared
    else:
        from mkdata.demo import make_sample_source

        source = make_sample_source(work / "source")
    out = {"source": str(source), "limit": limit, "runs": []}
    for executor, workers in (("local", 1), ("local", 2), ("ray", 2)):
        dataset = work / f"{executor}-{workers}"
        start = time.perf_counter()
        summary = build_dataset(
            source,
            dataset,
            pipeline="preview",
            workers=workers,
            executor=executor,
            limit=limit,
            device=device,
        )
        seconds = time.perf_counter() - start
        rerun = (
            time.perf_counter()
        )  # the same build again: every built sample is fresh, nothing new (limit 0)
        again = build_dataset(
            source, dataset, pipeline="preview", workers=workers, limit=0, device=device
        )
        assert again.built == 0
        out["runs"].append(
            {
                "executor": executor,
                "workers": workers,
                "built": summary.built,
                "ok": summary.ok,
                "wall_s": seconds,
                "images_per_hour": 3600 * summary.built / seconds,
                "rerun_s": time.perf_counter() - rerun,
            }
        )
        print(out["runs"][-1], flush=True)
    shutil.rmtree(work, ignore_errors=True)
    return out


def catalog_rows(frame):
    """Catalog rows back as dicts (for timing a commit)."""
    for record in frame.to_dict(orient="records"):
        for key, value in record.items():
            if isinstance(value, np.ndarray):
                record[key] = value.tolist()
            elif value is pd.NaT or (isinstance(value, float) and np.isnan(value)):
                record[key] = None
        yield record


if __name__ == "__main__":
    raise SystemExit(main())
