"""The MediaPipe backend: geometry facts, several faces, faces cut by the border."""

from __future__ import annotations

import numpy as np
import pytest

from mkdata.errors import FaceCutError
from mkdata.geometry.face import FaceGeometry
from mkdata.io.images import load_image


def test_geometry_of_a_frontal_portrait(hopper):
    image, geometry = hopper
    assert geometry.vertices.shape == (468, 3) and geometry.normals.shape == (468, 3)
    assert geometry.iris is not None and geometry.iris.shape == (10, 3)
    assert 0.5 < geometry.score <= 1.0 and geometry.faces_found == 1
    x0, y0, x1, y1 = geometry.box
    assert 0 <= x0 < x1 <= image.width and 0 <= y0 < y1 <= image.height
    assert np.allclose(np.linalg.norm(geometry.normals, axis=1), 1, atol=1e-4)
    nose_tip = geometry.normals[1]
    assert nose_tip[2] < -0.7  # the nose tip faces the camera (normals point out of the face)
    yaw, pitch, roll = geometry.pose.yaw_pitch_roll
    assert abs(yaw) < 15 and abs(roll) < 15
    r = geometry.pose.rotation
    np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-9)
    again = FaceGeometry.from_dict(geometry.to_dict())
    np.testing.assert_allclose(again.vertices, geometry.vertices, atol=1e-3)


def test_several_faces_take_the_largest(portraits, detector):
    # tight crops, so both faces are large in the frame MediaPipe's detector sees
    big = load_image(portraits["grace_hopper"]).srgb8[60:400, 110:420]  # face about 183 px wide
    small = load_image(portraits["astronaut"]).srgb8[0:220, 130:330]  # face about 92 px wide
    canvas = np.full((340, 310 + 200, 3), 128, np.uint8)
    canvas[:, :310] = big
    canvas[60:280, 310:] = small
    geometry = detector.detect(canvas)
    assert geometry.faces_found == 2
    assert geometry.box[2] < 310  # the larger face, Grace Hopper's, on the left


def test_face_cut_by_the_border(hopper, detector):
    image, geometry = hopper
    cut = int(geometry.box[0] + 0.2 * geometry.face_width)  # through the outer corner of an eye
    with pytest.raises(FaceCutError, match="cut by the image border"):
        detector.detect(np.ascontiguousarray(image.srgb8[:, cut:]), source="cut.png")
    slight = int(
        geometry.box[0] + 0.02 * geometry.face_width
    )  # a sliver of cheek off the image: fine
    assert detector.detect(np.ascontiguousarray(image.srgb8[:, slight:])).faces_found == 1
