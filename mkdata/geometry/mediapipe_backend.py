"""MediaPipe FaceMesh geometry backend (static images, refined landmarks).

MediaPipe returns 478 landmarks (468 mesh vertices + 10 iris points) with x, y normalised by the
image width and height and z by the width, negative towards the camera. They are converted to the
image frame of :mod:`mkdata.geometry.face` (pixels, z away from the camera).
"""

from __future__ import annotations

import numpy as np
import torch

from mkdata.errors import FaceCutError, FaceNotFoundError, FaceTooSmallError
from mkdata.geometry.face import FaceGeometry, HeadPose
from mkdata.geometry.mediapipe_runtime import (  # noqa: F401 - the tessellation's names, re-exported
    mediapipe_contours,
    mediapipe_edges,
    mediapipe_solutions,
    native_stderr_silenced,
)
from mkdata.geometry.mesh import vertex_normals
from mkdata.geometry.pose import similarity_transform

N_MESH_VERTICES = 468
N_LANDMARKS = 478

#: Side of the square FaceMesh sees about a face the full-range detector found, in units of the
#: detection box's larger side (:meth:`MediaPipeFaceMesh.landmarks_in_crops`).
CROP_SCALE = 2.5
#: A face FaceMesh finds narrower than this share of the image's longer side is found again in
#: a crop about it (:meth:`MediaPipeFaceMesh._sharpened`).
SMALL_FACE = 0.2
#: A fit holds when FaceMesh, shown the face turned level, fits it again within this share of
#: its size, and is taken without a second look within ``SURE_FIT``
#: (:meth:`MediaPipeFaceMesh._largest_upright_face`).
UPRIGHT_AGREEMENT = 0.05
SURE_FIT = 0.015
#: A fit at a later turn of the photo replaces one that holds only if it moves under this share
#: of that one's movement.
CLEARLY_LESS = 0.5
#: Input side of MediaPipe's full-range face detector, in pixels.
DETECTOR_INPUT = 192
#: A face of the full-range detector that no FaceMesh fit of the whole photo covers (FaceMesh's
#: own detector misses the smaller faces of a group photo) is fitted in a crop about it when the
#: detector is at least this confident (its own default).
OTHER_FACE_CONFIDENCE = 0.5


class _Graphs:
    """The two MediaPipe graphs, created once per detector (not shareable across processes)."""

    def __init__(self, max_faces: int, min_confidence: float) -> None:
        solutions = mediapipe_solutions()
        face_detection, face_mesh = solutions.face_detection, solutions.face_mesh
        self.mesh = face_mesh.FaceMesh(
            static_image_mode=True,
            refine_landmarks=True,
            max_num_faces=max_faces,
            min_detection_confidence=min_confidence,
        )
        self.detection = face_detection.FaceDetection(
            model_selection=1, min_detection_confidence=0.2
        )

    def close(self) -> None:
        self.mesh.close()
        self.detection.close()


def _landmarks_px(result, height: int, width: int) -> list[np.ndarray]:
    faces = []
    for face in result.multi_face_landmarks or []:
        lm = np.array([[p.x, p.y, p.z] for p in face.landmark], dtype=np.float64)
        faces.append(np.stack([lm[:, 0] * width, lm[:, 1] * height, lm[:, 2] * width], axis=1))
    return faces


def _quarter_turns(points: np.ndarray, turns: int, height: int, width: int) -> np.ndarray:
    """Landmarks (K, 3) found in the (height, width) image turned by ``turns`` quarter turns
    counter-clockwise (``np.rot90``), in the image's own frame (depth is unchanged by a turn in
    the image plane)."""
    out = points.copy()
    x, y = points[:, 0], points[:, 1]
    if turns % 4 == 1:  # the turned image is (width, height); its (x, y) is (y, width - x) here
        out[:, 0], out[:, 1] = width - y, x
    elif turns % 4 == 2:
        out[:, 0], out[:, 1] = width - x, height - y
    elif turns % 4 == 3:  # its (x, y) is (height - y, x) here
        out[:, 0], out[:, 1] = y, height - x
    return out


def _eye_roll(points: np.ndarray) -> float:
    """In-plane angle (degrees, y down) of the line from the outer corner of the right eye to
    that of the left (landmarks 33 and 263): 0 for a level face."""
    dx, dy = points[263, 0] - points[33, 0], points[263, 1] - points[33, 1]
    return float(np.degrees(np.arctan2(dy, dx)))


def _box(points: np.ndarray) -> tuple[float, float, float, float]:
    return (
        float(points[:, 0].min()),
        float(points[:, 1].min()),
        float(points[:, 0].max()),
        float(points[:, 1].max()),
    )


def _mesh_box(points: np.ndarray) -> tuple[float, float, float, float]:
    return _box(points[:N_MESH_VERTICES])


def _covers(box: tuple, other: tuple) -> bool:
    """Whether ``box`` holds the centre of ``other`` (both (x0, y0, x1, y1))."""
    cx, cy = (other[0] + other[2]) / 2, (other[1] + other[3]) / 2
    return box[0] <= cx <= box[2] and box[1] <= cy <= box[3]


def _iou(a: tuple, b: tuple) -> float:
    ix = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    iy = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = ix * iy
    union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
    return inter / union if union > 0 else 0.0


class MediaPipeFaceMesh:
    """Detector backed by MediaPipe FaceMesh.

    Args:
        canonical_vertices: (468, 3) canonical face of the UV layout, for the head pose; the
            default layout's when None.
        triangles: (F, 3) mesh triangles for the normals; the default layout's when None.
        min_face_px: faces narrower than this (mesh extent, pixels) are refused.
        max_faces: how many faces MediaPipe looks for; the largest is kept.
        max_outside: the face counts as cut by the image border when more than this fraction of
            its mesh vertices lies outside the image, or when any eye or lip landmark does
            (texels that project outside the image just get visibility 0).
        min_confidence: MediaPipe's detection threshold.
    """

    name = "mediapipe"
    topology = "mp468"

    def __init__(
        self,
        *,
        canonical_vertices: np.ndarray | None = None,
        triangles: np.ndarray | None = None,
        min_face_px: int = 64,
        max_faces: int = 5,
        max_outside: float = 0.15,
        min_confidence: float = 0.5,
    ) -> None:
        if canonical_vertices is None or triangles is None:
            from mkdata.uv.layout import load_layout

            layout = load_layout()
            canonical_vertices = (
                layout.vertices if canonical_vertices is None else canonical_vertices
            )
            triangles = layout.triangles if triangles is None else triangles
        self.canonical_vertices = np.asarray(canonical_vertices, dtype=np.float64)
        self.triangles = np.asarray(triangles, dtype=np.int64)
        self.min_face_px = min_face_px
        self.max_faces = max_faces
        self.max_outside = max_outside
        self.min_confidence = min_confidence
        self._graphs: _Graphs | None = None
        contours = mediapipe_contours()
        self._core = sorted(
            {v for k in ("lips", "left_eye", "right_eye") for e in contours[k] for v in e}
        )

    def __enter__(self) -> MediaPipeFaceMesh:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        if self._graphs is not None:
            self._graphs.close()
            self._graphs = None

    def _graph(self) -> _Graphs:
        """MediaPipe's graphs, made at their first use (call inside ``native_stderr_silenced``)."""
        if self._graphs is None:
            self._graphs = _Graphs(self.max_faces, self.min_confidence)
        return self._graphs

    def landmarks(self, srgb8: np.ndarray) -> list[np.ndarray]:
        """All faces' (478, 3) landmarks in the image frame, unsorted."""
        image = np.ascontiguousarray(srgb8, dtype=np.uint8)
        with native_stderr_silenced():
            result = self._graph().mesh.process(image)
        return _landmarks_px(result, image.shape[0], image.shape[1])

    def landmarks_in_crops(
        self,
        srgb8: np.ndarray,
        detections: list | None = None,
        faces: list[np.ndarray] | None = None,
    ) -> list[np.ndarray]:
        """Faces too small in the frame for FaceMesh's own detector: MediaPipe's full-range face
        detector finds them (``detections`` of :meth:`_detections`, found here when None), and
        FaceMesh runs on a square crop about each (:meth:`_landmarks_about`). Landmarks (478, 3)
        in the image's frame; a face two crops both hold is returned once. Given ``faces``
        (FaceMesh's fits of the whole image), the detections one of them covers are skipped,
        the others are fitted where the detector is at least ``OTHER_FACE_CONFIDENCE`` sure,
        and the faces are returned with the new ones after them."""
        image = np.ascontiguousarray(srgb8, dtype=np.uint8)
        if detections is None:
            detections = self._detections(image)
        fitted = list(faces or [])
        for box, confidence in detections[: self.max_faces]:
            if faces is not None and (
                confidence < OTHER_FACE_CONFIDENCE
                or any(_covers(_mesh_box(f), box) for f in fitted)
            ):
                continue
            for points in self._landmarks_about(image, box):
                if all(_iou(_mesh_box(points), _mesh_box(f)) < 0.5 for f in fitted):
                    fitted.append(points)
        return fitted

    def _landmarks_about(self, image: np.ndarray, box: tuple) -> list[np.ndarray]:
        """FaceMesh on the square about ``box`` (x0, y0, x1, y1), ``CROP_SCALE`` times its larger
        side and clipped to the image; landmarks in the image's frame."""
        h, w = image.shape[:2]
        cx, cy = (box[0] + box[2]) / 2, (box[1] + box[3]) / 2
        half = CROP_SCALE * max(box[2] - box[0], box[3] - box[1]) / 2
        x0, y0 = max(0, int(cx - half)), max(0, int(cy - half))
        x1, y1 = min(w, int(np.ceil(cx + half))), min(h, int(np.ceil(cy + half)))
        if x1 - x0 < 2 or y1 - y0 < 2:
            return []
        offset = np.array([x0, y0, 0.0])
        return [points + offset for points in self.landmarks(image[y0:y1, x0:x1])]

    def _sharpened(self, image: np.ndarray, points: np.ndarray) -> np.ndarray:
        """A face FaceMesh found small in the whole image (narrower than ``SMALL_FACE`` of its
        longer side), found again in a crop about it, where FaceMesh sees it at the size its
        landmark model works at; the whole image's landmarks where the crop finds no face
        there."""
        box = _mesh_box(points)
        if box[2] - box[0] >= SMALL_FACE * max(image.shape[:2]):
            return points
        best, found = 0.5, points
        for candidate in self._landmarks_about(image, box):
            overlap = _iou(box, _mesh_box(candidate))
            if overlap > best:
                best, found = overlap, candidate
        return found

    def _detections(
        self, image: np.ndarray
    ) -> list[tuple[tuple[float, float, float, float], float]]:
        """(box, score) of the faces the full-range detector finds, box (x0, y0, x1, y1) in
        pixels, most confident first: on the whole image, and where it finds none, on
        overlapping tiles of half, then a quarter of the image's longer side (no smaller than
        the detector's 192-pixel input), which show it a small face larger."""
        h, w = image.shape[:2]
        boxes: list[tuple[float, float, float, float]] = []
        scores: list[float] = []
        tile = max(h, w)
        while True:
            step = max(tile // 2, 1)
            for y0 in range(0, max(h - tile, 0) + step, step):
                for x0 in range(0, max(w - tile, 0) + step, step):
                    window = np.ascontiguousarray(image[y0 : y0 + tile, x0 : x0 + tile])
                    th, tw = window.shape[:2]
                    with native_stderr_silenced():
                        found = self._graph().detection.process(window).detections or []
                    for det in found:
                        r = det.location_data.relative_bounding_box
                        box = (
                            x0 + r.xmin * tw,
                            y0 + r.ymin * th,
                            x0 + (r.xmin + r.width) * tw,
                            y0 + (r.ymin + r.height) * th,
                        )
                        if all(_iou(box, other) < 0.5 for other in boxes):
                            boxes.append(box)
                            scores.append(float(det.score[0]))
            tile //= 2
            if boxes or tile < DETECTOR_INPUT or tile < max(h, w) // 4:
                break
        order = np.argsort(scores, kind="stable")[::-1]
        return [(boxes[i], scores[i]) for i in order]

    def _faces(self, srgb8: np.ndarray) -> tuple[list[np.ndarray], list]:
        """(faces, detections): FaceMesh on the whole image, each face small in it found again
        in a crop about it, and crops about the faces of the full-range detector (its
        ``detections``) that FaceMesh did not fit."""
        image = np.ascontiguousarray(srgb8, dtype=np.uint8)
        detections = self._detections(image)
        faces = self.landmarks(image)
        if not faces:
            return self.landmarks_in_crops(image, detections), detections
        faces = [self._sharpened(image, points) for points in faces]
        return self.landmarks_in_crops(image, detections, faces), detections

    @staticmethod
    def _score(detections: list, box: tuple) -> float:
        """The full-range detector's confidence in the face of ``box`` (NaN where none of its
        ``detections`` overlaps it)."""
        best, score = 0.0, float("nan")
        for candidate, confidence in detections:
            iou = _iou(box, candidate)
            if iou > best:
                best, score = iou, confidence
        return score if best > 0.2 else float("nan")

    def _largest_upright_face(
        self, srgb8: np.ndarray, source: str
    ) -> tuple[np.ndarray, int, float]:
        """The largest face's (478, 3) landmarks in the image's frame, the number of faces
        found in the image turned by the quarter turns the face was found at (0, 2, 1 or 3,
        counter-clockwise), and the full-range detector's confidence in the face there.

        FaceMesh finds faces rolled up to about 90 degrees either way; past that it finds
        nothing or fits the face the wrong way up, and such a fit moves when FaceMesh is shown
        the face turned level (:meth:`_movement`). A fit that moves under ``SURE_FIT`` is taken
        as it is. Otherwise the photo is looked at again half a turn round (an upside-down photo
        whose camera wrote no orientation tag), and that fit is taken instead if it moves under
        ``CLEARLY_LESS`` times as much (a face fitted the wrong way up can move little too).
        Failing a fit that moves under ``UPRIGHT_AGREEMENT``, a quarter turn either way."""
        h, w = srgb8.shape[:2]
        found_any = False
        best: tuple[float, np.ndarray, int, float] | None = None
        for turn in (0, 2, 1, 3):
            frame = np.ascontiguousarray(np.rot90(srgb8, turn))
            faces, detections = self._faces(frame)
            if faces:
                found_any = True
                areas = [(b[2] - b[0]) * (b[3] - b[1]) for b in map(_mesh_box, faces)]
                points = faces[int(np.argmax(areas))]
                moved = self._movement(frame, points)
                found = (
                    _quarter_turns(points, turn, h, w),
                    len(faces),
                    self._score(detections, _mesh_box(points)),
                )
                if best is None and moved < SURE_FIT:
                    return found
                if moved < UPRIGHT_AGREEMENT and (best is None or moved < CLEARLY_LESS * best[0]):
                    best = (moved, *found)
            if turn == 2 and best is not None:
                break  # the photo as it is and half a turn round: one of the two
        if best is not None:
            return best[1:]
        raise FaceNotFoundError(
            "no face detected"
            + (" (the faces FaceMesh fitted did not hold when shown level)" if found_any else ""),
            source,
        )

    def _movement(self, image: np.ndarray, points: np.ndarray) -> float:
        """How far FaceMesh's fit moves when it is shown the square about the fit turned so that
        the fit's eyes are level: the median over the mesh vertices of the distance between the
        two fits, in units of the fit's size (inf where it finds no face then). A face fitted the
        wrong way up, or a fit of something that is not a face, moves."""
        from PIL import Image

        box = _mesh_box(points)
        size = max(box[2] - box[0], box[3] - box[1], 1.0)
        half = CROP_SCALE * size / 2
        side = int(np.ceil(2 * half))
        x0 = int((box[0] + box[2]) / 2 - half)
        y0 = int((box[1] + box[3]) / 2 - half)
        crop = Image.fromarray(image).crop((x0, y0, x0 + side, y0 + side))  # black outside
        level = _eye_roll(points)
        turned = crop.rotate(level, resample=Image.Resampling.BILINEAR, center=(side / 2, side / 2))
        again = self.landmarks(np.asarray(turned))
        if not again:
            return float("inf")
        refit = max(again, key=lambda f: np.ptp(f[:N_MESH_VERTICES, 0]))[:N_MESH_VERTICES, :2]
        # back from the turned crop: a turn by `level` counter-clockwise on the screen (y down)
        t = np.radians(level)
        back = np.array([[np.cos(t), np.sin(t)], [-np.sin(t), np.cos(t)]])
        centre = np.array([side / 2, side / 2])
        refit = (refit - centre) @ back + centre + [x0, y0]
        moved = np.linalg.norm(refit - points[:N_MESH_VERTICES, :2], axis=1)
        return float(np.median(moved)) / size

    def detect(self, srgb8: np.ndarray, *, source: str = "<image>") -> FaceGeometry:
        """Detect the largest face. See :class:`~mkdata.geometry.face.GeometryBackend`."""
        if srgb8.ndim != 3 or srgb8.shape[2] != 3 or srgb8.dtype != np.uint8:
            raise ValueError(f"expected an (H, W, 3) uint8 image, got {srgb8.shape} {srgb8.dtype}")
        h, w = srgb8.shape[:2]
        if min(h, w) < self.min_face_px:
            raise FaceTooSmallError(
                f"image is {w}x{h} pixels, too small to hold a face of {self.min_face_px} px",
                source,
            )
        points, faces_found, score = self._largest_upright_face(srgb8, source)
        box = _mesh_box(points)
        width = box[2] - box[0]
        if width < self.min_face_px:
            raise FaceTooSmallError(
                f"face is {width:.0f} px wide, below the minimum of {self.min_face_px} px", source
            )
        mesh = points[:N_MESH_VERTICES]
        outside = (mesh[:, 0] < 0) | (mesh[:, 0] > w) | (mesh[:, 1] < 0) | (mesh[:, 1] > h)
        fraction = float(outside.mean())
        if fraction > self.max_outside or outside[self._core].any():
            raise FaceCutError(
                f"face is cut by the image border ({fraction:.0%} of the mesh outside the image"
                + (", eyes or lips among it)" if outside[self._core].any() else ")"),
                source,
            )
        mesh = points[:N_MESH_VERTICES]
        rotation, translation, scale = similarity_transform(self.canonical_vertices, mesh)
        normals = vertex_normals(torch.from_numpy(mesh), torch.from_numpy(self.triangles)).numpy()
        return FaceGeometry(
            vertices=mesh.astype(np.float32),
            normals=normals.astype(np.float32),
            topology=self.topology,
            pose=HeadPose(rotation=rotation, translation=translation, scale=scale),
            score=score,
            box=box,
            faces_found=faces_found,
            image_size=(h, w),
            iris=points[N_MESH_VERTICES:].astype(np.float32)
            if len(points) > N_MESH_VERTICES
            else None,
            backend=self.name,
            extra={"outside_fraction": fraction},
        )
