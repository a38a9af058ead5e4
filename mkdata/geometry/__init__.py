"""Face geometry: detected meshes, head pose, mesh utilities and the geometry backends."""

from mkdata.geometry.face import FaceGeometry, GeometryBackend, HeadPose

__all__ = ["FaceGeometry", "GeometryBackend", "HeadPose"]
