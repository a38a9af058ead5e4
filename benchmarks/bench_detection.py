"""Faces small in their frame, and faces rolled past a quarter turn: how many the MediaPipe
backend finds, and how well.

    python benchmarks/bench_detection.py framing ../shared/data/wild-sample \
        ../shared/data/ladn-sample --factors 1,2,4,6,8,12 \
        --out benchmarks/results/detection_framing.json
    python benchmarks/bench_detection.py rotation ../shared/data/wild-sample \
        ../shared/data/ladn-sample --out benchmarks/results/detection_rotation.json

``framing``: each portrait of the folders (every image under them, masks left out) is pasted
into grey canvases ``--factors`` times its width and height (a half-body or group framing, the
face a fraction of the frame) and detected two ways: FaceMesh on the whole canvas (the backend
before the full-range fallback) and the backend (``MediaPipeFaceMesh.detect``). Per factor: the
faces found, and the median landmark error of the backend against the portrait alone moved by
its offset, in face widths.

``rotation``: each portrait turned by 15, 30, ..., 345 degrees (``PIL.Image.rotate`` on a grey
canvas) and detected by the backend and by what it did before the fits were checked: FaceMesh
on the photo, and where that finds nothing, half a turn round. A result is right when its roll
is within 20 degrees of the portrait's own plus the turn, wrong otherwise, or refused.

``upright``: the portraits as they are: how far FaceMesh's fit moves when shown level (what
the check measures), how many come back from the backend as FaceMesh's own fit of the whole
photo (so unchanged by the crops and the check), and the seconds of FaceMesh alone and of the
backend's ``detect``.

    python benchmarks/bench_detection.py upright ../shared/data/mt-sample \
        ../shared/data/ladn-sample ../shared/data/wild-sample ../shared/data/faces-256 \
        --out benchmarks/results/detection_upright.json

``CROP_SCALE``, ``SMALL_FACE`` were chosen on grace_hopper.jpg framed so, and
``UPRIGHT_AGREEMENT``, ``SURE_FIT`` on grace_hopper.jpg turned so and on how far the fits of
the shared collections' portraits move as they are (at most 0.025 of the face).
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


def portraits(folders: list[Path], every: int = 1) -> list[Path]:
    """The images under the folders (masks and label maps left out), sorted, every ``every``-th
    of each folder."""
    found = []
    for folder in folders:
        images = [
            path
            for path in sorted(folder.rglob("*"))
            if path.suffix.lower() in SUFFIXES
            and not any(part.lower().startswith(("mask", "seg")) for part in path.parts)
        ]
        found += images[every - 1 :: every]
    return found


def framed(srgb8: np.ndarray, factor: int) -> tuple[np.ndarray, np.ndarray]:
    h, w = srgb8.shape[:2]
    canvas = np.full((h * factor, w * factor, 3), 110, np.uint8)
    oy, ox = (h * factor - h) // 3, (w * factor - w) // 2
    canvas[oy : oy + h, ox : ox + w] = srgb8
    return canvas, np.array([ox, oy], dtype=np.float64)


def bench_framing(detector: MediaPipeFaceMesh, paths: list[Path], factors: list[int]) -> list:
    rows = {
        f: {
            "portraits": 0,
            "facemesh_alone": 0,
            "found": 0,
            "errors": [],
            "seconds": [],
            "share": [],
            "cases": [],
        }
        for f in factors
    }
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
            row["cases"].append((str(path), row["errors"][-1]))
        print(path.name, flush=True)
    out = []
    for factor in factors:
        row = rows[factor]
        errors = np.array(row["errors"])
        out.append(
            {
                "factor": factor,
                "face_share_of_width_median": float(np.median(row["share"])),
                "face_share_of_width_min": float(np.min(row["share"])),
                "portraits": row["portraits"],
                "facemesh_alone": row["facemesh_alone"],
                "found": row["found"],
                "missed": row["portraits"] - row["found"],
                "landmark_error_median": float(np.median(errors)) if len(errors) else None,
                "landmark_error_p90": float(np.quantile(errors, 0.9)) if len(errors) else None,
                "landmark_error_over_0.05": int((errors > 0.05).sum()),
                "seconds_median": float(np.median(row["seconds"])) if row["seconds"] else None,
                "worst": sorted(row["cases"], key=lambda c: -c[1])[:5],
            }
        )
    return out


def _unchecked_roll(detector: MediaPipeFaceMesh, image: np.ndarray) -> float | None:
    """The roll of the backend before its fits were checked: FaceMesh's largest face on the
    photo, or where it finds none, half a turn round."""
    from mkdata.geometry.pose import similarity_transform

    h, w = image.shape[:2]
    faces = detector.landmarks(image)
    turned = False
    if not faces:
        faces, turned = detector.landmarks(np.ascontiguousarray(image[::-1, ::-1])), True
    if not faces:
        return None
    points = max(faces, key=lambda f: np.ptp(f[:N_MESH_VERTICES, 0]))[:N_MESH_VERTICES].copy()
    if turned:
        points[:, 0], points[:, 1] = w - points[:, 0], h - points[:, 1]
    rotation, _, _ = similarity_transform(detector.canonical_vertices, points)
    from mkdata.geometry.face import HeadPose

    return HeadPose(rotation=rotation, translation=np.zeros(3), scale=1.0).yaw_pitch_roll[2]


def bench_rotation(detector: MediaPipeFaceMesh, paths: list[Path], step: int) -> dict:
    from PIL import Image

    counts = {
        way: {"right": 0, "wrong": 0, "refused": 0} for way in ("backend", "before_the_check")
    }
    wrong: dict[str, list] = {"backend": [], "before_the_check": []}
    seconds = []
    for path in paths:
        photo = Image.fromarray(load_image(path).srgb8)
        try:
            upright = detector.detect(np.asarray(photo), source=str(path))
        except MkdataError:
            continue
        base = upright.pose.yaw_pitch_roll[2]
        for angle in range(step, 360, step):
            image = np.ascontiguousarray(
                photo.rotate(angle, expand=True, fillcolor=(110, 110, 110))
            )
            start = time.perf_counter()
            try:
                roll = detector.detect(image, source=str(path)).pose.yaw_pitch_roll[2]
            except MkdataError:
                roll = None
            seconds.append(time.perf_counter() - start)
            for way, found in (
                ("backend", roll),
                ("before_the_check", _unchecked_roll(detector, image)),
            ):
                if found is None:
                    counts[way]["refused"] += 1
                    continue
                error = (found - (base + angle) + 180) % 360 - 180
                right = abs(error) < 20
                counts[way]["right" if right else "wrong"] += 1
                if not right:
                    wrong[way].append((path.name, angle, round(float(error))))
        print(path.name, flush=True)
    return {
        "step_degrees": step,
        "counts": counts,
        "wrong": {way: cases[:20] for way, cases in wrong.items()},
        "backend_seconds_median": float(np.median(seconds)) if seconds else None,
    }


def bench_upright(detector: MediaPipeFaceMesh, paths: list[Path], repeats: int = 3) -> dict:
    """The portraits as they are: how far each fit moves when shown level, whether the backend
    returns FaceMesh's own fit of the whole photo (the landmarks the backend gave before the
    crops and the check, to float32), the photos it counts more than one face in, and the time
    of each (medians of ``repeats``)."""
    moved, same, alone_s, backend_s, changed, several = [], 0, [], [], [], {}
    for path in paths:
        image = np.ascontiguousarray(load_image(path).srgb8)
        faces = detector.landmarks(image)
        if not faces:
            continue
        largest = max(faces, key=lambda f: np.ptp(f[:N_MESH_VERTICES, 0]))
        moved.append(detector._movement(image, largest))
        geometry = detector.detect(image, source=str(path))
        if geometry.faces_found > 1:
            several[str(path)] = geometry.faces_found
        own = largest[:N_MESH_VERTICES].astype(np.float32)
        if np.array_equal(geometry.vertices, own):
            same += 1
        else:
            changed.append(str(path))
        for times, call in (
            (alone_s, lambda: detector.landmarks(image)),
            (backend_s, lambda: detector.detect(image, source=str(path))),
        ):
            runs = []
            for _ in range(repeats):
                start = time.perf_counter()
                call()
                runs.append(time.perf_counter() - start)
            times.append(float(np.median(runs)))
        print(path.name, flush=True)
    moves = np.array(moved)
    return {
        "portraits": len(moved),
        "backend_returns_facemesh_own_fit": same,
        "changed": changed[:20],
        "several_faces": several,
        "movement_median": float(np.median(moves)),
        "movement_p99": float(np.quantile(moves, 0.99)),
        "movement_max": float(moves.max()),
        "facemesh_alone_seconds_median": float(np.median(alone_s)),
        "backend_seconds_median": float(np.median(backend_s)),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("mode", choices=("framing", "rotation", "upright"))
    parser.add_argument("folders", nargs="+", type=Path)
    parser.add_argument("--factors", default="1,2,4,6,8,12")
    parser.add_argument("--step", type=int, default=15, help="rotation: degrees between turns")
    parser.add_argument("--every", type=int, default=1, help="every N-th image of each folder")
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args(argv)
    detector = MediaPipeFaceMesh()
    paths = portraits(args.folders, args.every)
    result = {
        "benchmark": f"detection_{args.mode}",
        "command": " ".join(["python", *sys.argv]),
        "machine": platform.processor() or platform.machine(),
        "folders": [str(f) for f in args.folders],
    }
    if args.mode == "framing":
        result["factors"] = bench_framing(
            detector, paths, [int(f) for f in args.factors.split(",")]
        )
    elif args.mode == "rotation":
        result.update(bench_rotation(detector, paths, args.step))
    else:
        result.update(bench_upright(detector, paths))
    detector.close()
    out = args.out or Path(f"bench-results/detection_{args.mode}.json")
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=1))
    print(json.dumps({k: v for k, v in result.items() if k not in ("wrong",)}, indent=1)[:3000])
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
