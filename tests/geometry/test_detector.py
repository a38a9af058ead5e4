"""The MediaPipe backend: geometry facts, several faces, faces cut by the border."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from mkdata.errors import FaceCutError, FaceNotFoundError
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


def test_a_group_photo_counts_the_faces_facemesh_alone_misses(portraits, detector):
    """The photos whole, side by side (a group shot): FaceMesh's own detector fits only Grace
    Hopper's face; the astronaut's (about a tenth of the width) is found by the full-range
    detector and fitted in a crop, so ``faces_found`` counts both, and the larger is taken."""
    grace = load_image(portraits["grace_hopper"]).srgb8  # 512 x 600
    astronaut = load_image(portraits["astronaut"]).srgb8  # 512 x 512
    canvas = np.full((600, 1024, 3), 90, np.uint8)
    canvas[:, :512] = grace
    canvas[44:556, 512:] = astronaut
    assert len(detector.landmarks(canvas)) == 1  # what the crops are for
    geometry = detector.detect(canvas, source="two.png")
    assert geometry.faces_found == 2
    assert geometry.box[2] < 512  # Grace Hopper's, the larger face
    for points, photo, offset in (
        (geometry.vertices, grace, (0, 0)),
        (next(f for f in detector._faces(canvas)[0] if f[:, 0].mean() > 512), astronaut, (512, 44)),
    ):
        own = detector.detect(photo)  # each face's fit in its own photo
        error = np.linalg.norm(points[:468, :2] - (own.vertices[:, :2] + offset), axis=1)
        assert np.median(error) < 0.02 * own.face_width


def test_face_cut_by_the_border(hopper, detector):
    image, geometry = hopper
    cut = int(geometry.box[0] + 0.2 * geometry.face_width)  # through the outer corner of an eye
    with pytest.raises(FaceCutError, match="cut by the image border"):
        detector.detect(np.ascontiguousarray(image.srgb8[:, cut:]), source="cut.png")
    slight = int(
        geometry.box[0] + 0.02 * geometry.face_width
    )  # a sliver of cheek off the image: fine
    assert detector.detect(np.ascontiguousarray(image.srgb8[:, slight:])).faces_found == 1


def test_detection_imports_no_drawing_helpers_and_they_still_work(portraits):
    """MediaPipe's drawing helpers (which import matplotlib.pyplot) are deferred: a process that
    detects faces does not import matplotlib, and one that draws gets the real helpers; the rest
    of mediapipe (its Tasks API) is there as before."""
    code = (
        "import sys\n"
        "from mkdata.geometry.mediapipe_backend import MediaPipeFaceMesh\n"
        "from mkdata.io.images import load_image\n"
        f"image = load_image({str(portraits['grace_hopper'])!r})\n"
        "geometry = MediaPipeFaceMesh().detect(image.srgb8)\n"
        "print(geometry.faces_found, 'matplotlib' in sys.modules)\n"
        "import mediapipe as mp\n"
        "from mediapipe.python.solutions.drawing_utils import DrawingSpec\n"
        "style = mp.solutions.drawing_styles.get_default_face_mesh_tesselation_style()\n"
        "utils = mp.solutions.drawing_utils\n"
        "print(DrawingSpec is utils.DrawingSpec, style.thickness, callable(utils.draw_landmarks),\n"
        "      'matplotlib.pyplot' in sys.modules)\n"
        "from mediapipe.tasks.python import vision\n"
        "print(vision.FaceLandmarker is mp.tasks.vision.FaceLandmarker,\n"
        "      mp.tasks.BaseOptions.__name__)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == [
        *("1", "False"),
        *("True", "1", "True", "True"),
        *("True", "BaseOptions"),
    ]


def test_an_upside_down_portrait_is_found_half_a_turn_round(hopper, detector):
    """FaceMesh alone finds no face in the photo turned by 180 degrees; the backend looks again
    half a turn round and returns the landmarks in the turned photo's own frame: the upright
    face's, turned."""
    image, upright = hopper
    h, w = image.srgb8.shape[:2]
    turned = np.ascontiguousarray(image.srgb8[::-1, ::-1])
    assert detector.landmarks(turned) == []  # what the fallback is for
    geometry = detector.detect(turned, source="turned.png")
    expected = upright.vertices.copy()
    expected[:, 0], expected[:, 1] = w - expected[:, 0], h - expected[:, 1]
    error = np.linalg.norm(geometry.vertices[:, :2] - expected[:, :2], axis=1)
    assert np.median(error) < 0.01 * upright.face_width, np.median(error)
    assert abs(abs(geometry.pose.yaw_pitch_roll[2]) - 180) < 15
    assert 0.5 < geometry.score <= 1.0
    assert geometry.normals[1][2] < -0.7  # the nose tip still faces the camera


def _framed(srgb8: np.ndarray, factor: int) -> tuple[np.ndarray, tuple[int, int]]:
    """The photo on a grey canvas ``factor`` times its size (a half-body shot's framing):
    the canvas and the photo's (x, y) offset in it."""
    h, w = srgb8.shape[:2]
    canvas = np.full((h * factor, w * factor, 3), 110, np.uint8)
    oy, ox = (h * factor - h) // 3, (w * factor - w) // 2
    canvas[oy : oy + h, ox : ox + w] = srgb8
    return canvas, (ox, oy)


@pytest.mark.parametrize(
    ("name", "factor"),
    [("grace_hopper", 4), ("astronaut", 2), ("astronaut", 5)],
    ids=["hopper-9pct", "astronaut-9pct", "astronaut-4pct"],
)
def test_a_face_small_in_its_frame_is_found_through_the_full_range_detector(
    portraits, detector, name, factor
):
    """FaceMesh's own detector misses a face under about a tenth of the image's width; the
    full-range detector finds it (on tiles of the image where the face is smaller still), and
    FaceMesh on a crop about it gives the landmarks the photo alone gives, moved by the offset."""
    image = load_image(portraits[name]).srgb8
    alone = detector.detect(image, source=name)
    canvas, (ox, oy) = _framed(image, factor)
    assert detector.landmarks(canvas) == []  # what the crops are for
    geometry = detector.detect(canvas, source=f"{name}-framed.png")
    assert geometry.faces_found == 1 and geometry.image_size == canvas.shape[:2]
    assert geometry.face_width / canvas.shape[1] < 0.1
    error = np.linalg.norm(geometry.vertices[:, :2] - (alone.vertices[:, :2] + [ox, oy]), axis=1)
    assert np.median(error) < 0.02 * alone.face_width, np.median(error) / alone.face_width
    assert 0.5 < geometry.score <= 1.0


def test_a_large_image_without_a_face_is_still_refused(detector):
    noise = np.random.default_rng(0).integers(0, 256, (1600, 2400, 3), dtype=np.uint8)
    with pytest.raises(FaceNotFoundError, match="no face detected"):
        detector.detect(noise, source="noise.png")


@pytest.mark.parametrize("angle", [120, 150, 240])
def test_a_face_rolled_past_a_quarter_turn_is_fitted_the_right_way_up(hopper, detector, angle):
    """Past about 90 degrees of roll FaceMesh fits the face the wrong way up (or finds none);
    a fit that does not hold when shown the face level is dropped and the photo looked at a
    half or a quarter turn round, so the landmarks are the upright photo's, turned."""
    from PIL import Image

    image, upright = hopper
    photo = Image.fromarray(image.srgb8)
    turned = np.ascontiguousarray(photo.rotate(angle, expand=True, fillcolor=(110, 110, 110)))
    # where the upright landmarks go: a turn by `angle` counter-clockwise on the screen about
    # the photo's centre, then the centre of the enlarged canvas
    t = np.radians(angle)
    screen = np.array([[np.cos(t), np.sin(t)], [-np.sin(t), np.cos(t)]])
    centre = np.array([image.width, image.height]) / 2
    new_centre = np.array([turned.shape[1], turned.shape[0]]) / 2
    expected = (upright.vertices[:, :2] - centre) @ screen.T + new_centre
    raw = detector.landmarks(turned)
    if raw:  # what the check is for: FaceMesh's own fit, where it makes one, is elsewhere
        error = np.linalg.norm(raw[0][:468, :2] - expected, axis=1)
        assert np.median(error) > 0.1 * upright.face_width
    geometry = detector.detect(turned, source=f"turned-{angle}.png")
    error = np.linalg.norm(geometry.vertices[:, :2] - expected, axis=1)
    assert np.median(error) < 0.03 * upright.face_width, np.median(error) / upright.face_width
    roll = upright.pose.yaw_pitch_roll[2] + angle
    assert abs((geometry.pose.yaw_pitch_roll[2] - roll + 180) % 360 - 180) < 15
