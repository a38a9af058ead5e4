"""Shading models of the paper (Sec. 3.1): SH Lambertian diffuse shading and the virtual light
stage.

All functions are pure, batched and device-agnostic. Normals and light directions live in the image
frame (x right, y down, z away from the camera); the camera looks along +z, so the direction from
the surface towards the camera is v = (0, 0, -1).
"""

from mkdata.shading.light_stage import LightStage, blinn_phong, icosahedron_directions
from mkdata.shading.sh import (
    dominant_direction,
    one_light_colour,
    sh_basis,
    sh_shading,
    sh_uniform,
)

__all__ = [
    "LightStage",
    "blinn_phong",
    "dominant_direction",
    "icosahedron_directions",
    "one_light_colour",
    "sh_basis",
    "sh_shading",
    "sh_uniform",
]
