"""Evaluations on real portraits through a built dataset (a folder is built first):
the paper's Table 1 protocol and false makeup on non-makeup faces."""

from __future__ import annotations

import json
from pathlib import Path

from mkdata.errors import MkdataError, check_number
from mkdata.evaluation.synthetic import summarise

#: The paper's Table 1 (MT / LADN): RMSE 0.053-0.063, SSIM 0.951-0.968, LPIPS 0.062-0.102.
PAPER_TABLE1 = {"rmse": [0.053, 0.063], "ssim": [0.951, 0.968], "lpips": [0.062, 0.102]}
TABLE1_ROWS = ("coarse_no_specular", "coarse", "refined", "final")


def as_dataset(
    path: Path,
    work: Path,
    *,
    pipeline: str = "preview",
    workers: int | None = None,
    limit: int | None = None,
    on_row=None,
) -> Path:
    """``path`` if it is a dataset, else the dataset built from it into ``work``."""
    if (path / "catalog").exists():
        return path
    from mkdata.dataset import build_dataset

    build_dataset(path, work, pipeline=pipeline, workers=workers, limit=limit, on_row=on_row)
    return work


def evaluate_real(dataset: Path) -> dict:
    """Table 1 rows (RMSE and SSIM in the image skin, sRGB) of every ok sample; LPIPS needs
    weights that are not available here and is not reported."""
    from mkdata.dataset.catalog import read_catalog
    from mkdata.dataset.store import read_dataset_file

    frame = read_catalog(dataset, "status == 'ok'")
    rows = []
    for _, r in frame.iterrows():
        metrics = read_dataset_file(
            dataset, f"{Path(r['exr_path']).parent.as_posix()}/metrics.json"
        )
        row = {
            "id": r["id"],
            "source_path": r["source_path"],
            "label": r["label"],
            "thumbnails": list(r["thumbnails"]) if r["thumbnails"] is not None else [],
        }
        if metrics is not None:
            table = json.loads(metrics)["image_table1_srgb"]
            for name in TABLE1_ROWS:
                if name in table:
                    row[f"{name}_rmse"] = table[name]["rmse"]
                    row[f"{name}_ssim"] = table[name]["ssim"]
        else:  # built before metrics.json existed: the catalog's columns
            row.update(
                refined_rmse=r["recon_rmse"],
                refined_ssim=r["recon_ssim"],
                coarse_rmse=r["coarse_rmse"],
            )
        rows.append(row)
    keys = [f"{n}_{m}" for n in TABLE1_ROWS for m in ("rmse", "ssim")]
    by_label = {
        label: summarise([x for x in rows if x["label"] == label], keys)
        for label in sorted({x["label"] for x in rows})
    }
    return {
        "kind": "real",
        "dataset": str(dataset),
        "n": len(rows),
        "summary": summarise(rows, keys),
        "by_label": by_label,
        "paper_table1": PAPER_TABLE1,
        "lpips": "not computed (no LPIPS weights)",
        "cases": rows,
        "rank_by": "final_rmse" if any("final_rmse" in x for x in rows) else "refined_rmse",
    }


def evaluate_false_makeup(dataset: Path, threshold: float = 0.02) -> dict:
    """Mean 1 - A over the UV skin on the non-makeup samples (every sample when none is
    labelled); ``threshold`` in [0, 1]."""
    check_number("--threshold", threshold, at_least=0, at_most=1)
    from mkdata.dataset.catalog import read_catalog

    frame = read_catalog(dataset, "status == 'ok'")
    labelled = frame[frame["label"] == "non-makeup"]
    faces = labelled if len(labelled) else frame[frame["label"] == "unknown"]
    if len(faces) == 0:
        raise MkdataError(
            f"no face to measure: none of the {len(frame)} ok samples is non-makeup or unlabelled",
            dataset,
        )
    rows = [
        {
            "id": r["id"],
            "source_path": r["source_path"],
            "false_makeup": float(r["mean_makeup"]),
            "coverage": float(r["makeup_coverage"]),
            "thumbnails": list(r["thumbnails"]) if r["thumbnails"] is not None else [],
        }
        for _, r in faces.iterrows()
    ]
    return {
        "kind": "false-makeup",
        "dataset": str(dataset),
        "n": len(rows),
        "threshold": threshold,
        "faces_over_threshold": sum(r["false_makeup"] > threshold for r in rows),
        "labels_used": "non-makeup" if len(labelled) else "unknown (unlabelled folder: every face)",
        "summary": summarise(rows, ("false_makeup", "coverage")),
        "cases": rows,
        "rank_by": "false_makeup",
    }
