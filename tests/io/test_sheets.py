"""Contact sheets: a photo's panels show its face when the face is small in the frame."""

from __future__ import annotations

import numpy as np
from PIL import Image

from mkdata.io.sheets import FACE_CONTEXT, Panel, face_window, save_sheet


def test_a_face_filling_its_photo_shows_the_whole_photo():
    # a head-and-shoulders portrait: the grown box covers most of the photo
    assert face_window((150.0, 120.0, 350.0, 380.0), 600, 512) is None


def test_a_small_face_shows_its_box_grown_on_each_side_and_clipped():
    box = (1000.0, 200.0, 1200.0, 450.0)  # 200 x 250 in a 3000 x 2000 photo
    x0, y0, x1, y1 = face_window(box, 2000, 3000)
    grow_x, grow_y = FACE_CONTEXT * 200, FACE_CONTEXT * 250
    assert (x0, x1) == (int(1000 - grow_x), int(np.ceil(1200 + grow_x)))
    assert (y0, y1) == (max(0, int(200 - grow_y)), int(np.ceil(450 + grow_y)))
    assert y0 == 12  # clipped at the top only where it reaches the border
    near_corner = face_window((5.0, 5.0, 105.0, 125.0), 2000, 3000)
    assert near_corner[:2] == (0, 0)


def test_a_windowed_panel_shows_only_its_window(tmp_path):
    photo = np.zeros((400, 1200, 3), np.float32)
    photo[100:300, 500:700] = 1.0  # the "face", white on black
    window = (500, 100, 700, 300)
    path = save_sheet(
        tmp_path / "s.png",
        [Panel(photo, "whole"), Panel(photo, "face", window=window)],
        height=64,
    )
    sheet = np.asarray(Image.open(path).convert("L"), dtype=np.float32)
    # tiles: 4 px gaps, 18 px captions; the whole photo is 192 px wide at 64 px, the window 64
    whole = sheet[22 + 8 : 22 + 56, 4 : 4 + 192]
    face = sheet[22 + 8 : 22 + 56, 4 + 192 + 4 + 8 : 4 + 192 + 4 + 56]
    assert sheet.shape[1] == 4 + 192 + 4 + 64 + 4
    assert face.min() > 240  # all face
    assert whole.mean() < 0.3 * 255  # mostly background
