"""Faces small in their frame: how many the MediaPipe backend finds, and how well.

    python benchmarks/bench_small_faces.py ../shared/data/wild-sample ../shared/data/ladn-sample \
        --out benchmarks/results/small_faces.json

Each portrait of the folders (every image under them, masks left out) is pasted into grey
canvases ``--factors`` times its width and height (a half-body or group framing, the face a
fraction of the frame), and detected three ways: FaceMesh on the whole canvas (the backend before
the full-range fallback), the backend (``MediaPipeFaceMesh.detect``), and, for reference, the
portrait alone. Per factor the JSON gives the faces found and the median landmark error of the
backend against the portrait alone moved by its offset, in face widths. ``CROP_SCALE`` and
``SMALL_FACE`` were chosen on grace_hopper.jpg framed so; these folders were not looked at for
them.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

import numpy as np

from mkdata.errors import MkdataError
from mkdata.geometry.mediapipe_backend import N_MESH_VERTICES, MediaPipeFaceMesh
from mkdata.io.images import load_image

SUFFIXES = {".jpg", ".jpeg", ".png"}


def portraits(folders: list[Path]) -> list[Path]:
    found = []
    for folder in folders:
        for path in sorted(folder.rglob("*")):
            parts = {p.lower() for p in path.parts}
            if path.suffix.lower() in SUFFIXES and not parts & {"masks", "segs", "seg"}:
                found.append(path)
    return found


def framed(srgb8: np.ndarray, factor: int) -> tuple[np.ndarray, np.ndarray]:
    h, w = srgb8.shape[:2]
    canvas = np.full((h * factor, w * factor, 3), 110, np.uint8)
    oy, ox = (h * factor - h) // 3, (w * factor - w) // 2
    canvas[oy : oy + h, ox : ox + w] = srgb8
    return canvas, np.array([ox, oy], dtype=np.float64)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("folders", nargs="+", type=Path)
    parser.add_argument("--factors", default="1,2,3,4,6")
    parser.add_argument("--out", type=Path, default=Path("bench-results/small_faces.json"))
    args = parser.parse_args(argv)
    factors = [int(f) for f in args.factors.split(",")]
    detector = MediaPipeFaceMesh()
    rows = {
        f: {
            "portraits": 0,
            "facemesh_alone": 0,
            "found": 0,
            "errors": [],
            "seconds": [],
            "share": [],
        }
        for f in factors
    }
    paths = portraits(args.folders)
    for path in paths:
        image = load_image(path).srgb8
        try:
            alone = detector.detect(image, source=str(path))
        except MkdataError:
            continue  # the portrait alone is refused: nothing to compare with
        width = alone.face_width
        for factor in factors:
            canvas, offset = framed(image, factor)
            row = rows[factor]
            row["portraits"] += 1
            row["share"].append(width / canvas.shape[1])
            row["facemesh_alone"] += bool(detector.landmarks(canvas))
            start = time.perf_counter()
            try:
                geometry = detector.detect(canvas, source=str(path))
            except MkdataError:
                row["seconds"].append(time.perf_counter() - start)
                continue
            row["seconds"].append(time.perf_counter() - start)
            row["found"] += 1
            moved = alone.vertices[:N_MESH_VERTICES, :2] + offset
            error = np.linalg.norm(geometry.vertices[:N_MESH_VERTICES, :2] - moved, axis=1)
            row["errors"].append(float(np.median(error) / width))
            row.setdefault("cases", []).append((str(path), row["errors"][-1]))
        print(path.name, flush=True)
    detector.close()
    result = {
        "benchmark": "small_faces",
        "command": " ".join(["python", *sys.argv]),
        "machine": platform.processor() or platform.machine(),
        "folders": [str(f) for f in args.folders],
        "factors": [],
    }
    for factor in factors:
        row = rows[factor]
        errors = np.array(row["errors"])
        result["factors"].append(
            {
                "factor": factor,
                "face_share_of_width_median": float(np.median(row["share"])),
                "face_share_of_width_min": float(np.min(row["share"])),
                "portraits": row["portraits"],
                "facemesh_alone": row["facemesh_alone"],
                "found": row["found"],
                "landmark_error_median": float(np.median(errors)) if len(errors) else None,
                "landmark_error_p90": float(np.quantile(errors, 0.9)) if len(errors) else None,
                "landmark_error_over_0.05": int((errors > 0.05).sum()),
                "seconds_median": float(np.median(row["seconds"])) if row["seconds"] else None,
                "worst": sorted(row.get("cases", []), key=lambda c: -c[1])[:5],
                "missed": row["portraits"] - row["found"],
            }
        )
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1))
    for r in result["factors"]:
        print(r)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
