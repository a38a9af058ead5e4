"""mkdata: UV-space makeup datasets and statistical makeup models from portrait collections.

The pipeline follows Yang, Taketomi and Kanamori, "Makeup Extraction of 3D Representation via
Illumination-Aware Image Decomposition" (Eurographics 2023). The steps live in their own modules:

- :mod:`mkdata.io` reads portraits (sRGB decoded to linear RGB) and writes EXR / PNG.
- :mod:`mkdata.geometry` detects the face mesh (MediaPipe FaceMesh backend).
- :mod:`mkdata.uv` holds the shared UV space (`mp468-v1`) and its semantic regions.
- :mod:`mkdata.render` rasterizes, unwraps images into UV space and renders UV maps back.
"""

__version__ = "0.1.0"
