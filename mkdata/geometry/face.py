"""What a geometry backend returns, and the interface every backend implements.

Coordinate frames:

- *image frame* (OpenCV camera convention): x to the right, y down, z away from the camera,
  all in pixels of the upright input image; pixel (row i, column j) covers
  [j, j+1] x [i, i+1] and its centre is (j + 0.5, i + 0.5).
- *canonical frame* of a face model: X towards the subject's left, Y up, Z out of the face
  (towards a viewer in front of it); units of the model (mp468-v1: centimetres, roughly).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

#: Rotation taking the canonical frame (Y up, Z to the viewer) to the image frame of a frontal face.
FRONTAL = np.diag([1.0, -1.0, -1.0])


@dataclass(frozen=True)
class HeadPose:
    """Weak-perspective camera: ``x_image = scale * rotation @ X_canonical + translation``.

    Attributes:
        rotation: (3, 3) proper rotation, canonical frame -> image frame.
        translation: (3,) in pixels (z is the mean depth of the mesh).
        scale: pixels per canonical unit.
    """

    rotation: np.ndarray
    translation: np.ndarray
    scale: float

    @property
    def relative_rotation(self) -> np.ndarray:
        """Rotation of the head relative to a frontal pose (identity when facing the camera)."""
        return FRONTAL.T @ self.rotation

    @property
    def yaw_pitch_roll(self) -> tuple[float, float, float]:
        """Euler angles in degrees of :attr:`relative_rotation` (R = Rz(roll) Ry(yaw) Rx(pitch))."""
        r = self.relative_rotation
        yaw = math.degrees(math.asin(float(np.clip(-r[2, 0], -1.0, 1.0))))
        pitch = math.degrees(math.atan2(float(r[2, 1]), float(r[2, 2])))
        roll = math.degrees(math.atan2(float(r[1, 0]), float(r[0, 0])))
        return yaw, pitch, roll

    def to_dict(self) -> dict:
        yaw, pitch, roll = self.yaw_pitch_roll
        return {
            "rotation": np.asarray(self.rotation).tolist(),
            "translation": np.asarray(self.translation).tolist(),
            "scale": float(self.scale),
            "yaw_deg": yaw,
            "pitch_deg": pitch,
            "roll_deg": roll,
        }

    @classmethod
    def from_dict(cls, data: dict) -> HeadPose:
        return cls(
            rotation=np.asarray(data["rotation"], dtype=np.float64),
            translation=np.asarray(data["translation"], dtype=np.float64),
            scale=float(data["scale"]),
        )


@dataclass(frozen=True)
class FaceGeometry:
    """One detected face.

    Attributes:
        vertices: (V, 3) float32 mesh vertices in the image frame (pixels, with depth).
        normals: (V, 3) float32 unit vertex normals in the image frame (pointing out of the face,
            so a surface facing the camera has a negative z component).
        topology: name of the mesh topology the vertices follow ("mp468").
        pose: weak-perspective head pose relative to the backend's canonical face.
        score: detection confidence in [0, 1] (NaN when the backend gives none).
        box: (x0, y0, x1, y1) face bounding box in pixels (extent of the mesh).
        faces_found: how many faces the image held; the largest was taken.
        image_size: (height, width) of the upright image.
        iris: (10, 3) iris landmarks (5 per eye, subject's left first) or None.
        backend: name of the backend that produced it.
    """

    vertices: np.ndarray
    normals: np.ndarray
    topology: str
    pose: HeadPose
    score: float
    box: tuple[float, float, float, float]
    faces_found: int
    image_size: tuple[int, int]
    iris: np.ndarray | None = None
    backend: str = "mediapipe"
    extra: dict = field(default_factory=dict)

    @property
    def face_width(self) -> float:
        return float(self.box[2] - self.box[0])

    def to_dict(self) -> dict:
        return {
            "topology": self.topology,
            "backend": self.backend,
            "image_size": list(self.image_size),
            "faces_found": int(self.faces_found),
            "score": None if math.isnan(self.score) else float(self.score),
            "box": [float(v) for v in self.box],
            "pose": self.pose.to_dict(),
            "vertices": np.round(np.asarray(self.vertices, dtype=np.float64), 4).tolist(),
            "normals": np.round(np.asarray(self.normals, dtype=np.float64), 5).tolist(),
            "iris": None if self.iris is None else np.round(self.iris, 4).tolist(),
            "frame": "image pixels: x right, y down, z away from the camera",
            "outside_fraction": float(self.extra.get("outside_fraction", 0.0)),
        }

    @classmethod
    def from_dict(cls, data: dict) -> FaceGeometry:
        score = data.get("score")
        return cls(
            vertices=np.asarray(data["vertices"], dtype=np.float32),
            normals=np.asarray(data["normals"], dtype=np.float32),
            topology=data["topology"],
            pose=HeadPose.from_dict(data["pose"]),
            score=float("nan") if score is None else float(score),
            box=tuple(float(v) for v in data["box"]),  # type: ignore[arg-type]
            faces_found=int(data["faces_found"]),
            image_size=(int(data["image_size"][0]), int(data["image_size"][1])),
            iris=None if data.get("iris") is None else np.asarray(data["iris"], dtype=np.float32),
            backend=data.get("backend", "mediapipe"),
        )


@runtime_checkable
class GeometryBackend(Protocol):
    """Interface of a face geometry backend (MediaPipe now, FLAME later).

    ``detect`` takes an upright sRGB uint8 image of shape (H, W, 3) and the file name (for error
    messages) and returns the largest face, or raises FaceNotFoundError / FaceTooSmallError /
    FaceCutError.
    """

    name: str
    topology: str

    def detect(self, srgb8: np.ndarray, *, source: str = "<image>") -> FaceGeometry: ...
