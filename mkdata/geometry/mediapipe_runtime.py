"""Importing and running MediaPipe quietly: its solutions without the drawing helpers it
imports and mkdata never uses (they import matplotlib), the FaceMesh topology the wheel carries,
and its native log lines kept off the terminal. The detection itself is
:mod:`mkdata.geometry.mediapipe_backend`.
"""

from __future__ import annotations

import contextlib
import os
import sys
import types

#: Parts of ``mediapipe`` that its own ``__init__`` imports and mkdata never uses, deferred to
#: their first use (:func:`_defer_unused_modules`): the drawing helpers, which import
#: matplotlib.pyplot (about 0.8 s of every process's start). Module name -> file under the
#: mediapipe package. (The Tasks API, 0.2 s more, cannot be deferred this way: ``mediapipe``
#: imports it as ``import mediapipe.tasks.python as tasks``, which needs its parent imported.)
_DEFERRED_MODULES = {
    "mediapipe.python.solutions.drawing_utils": "python/solutions/drawing_utils.py",
    "mediapipe.python.solutions.drawing_styles": "python/solutions/drawing_styles.py",
}


class _DeferredModule(types.ModuleType):
    """A module whose code runs at the first access to a name it does not have yet. The names the
    import system reads (``__spec__``, ``__name__``, ``__file__``, ...) are set beforehand, so
    ``import`` of it does not run it (unlike :class:`importlib.util.LazyLoader`, whose module
    runs at any attribute access, the import system's own included)."""

    def __getattr__(self, attr: str):
        state = self.__dict__
        if not state.get("_mkdata_deferred", False):
            raise AttributeError(f"module {self.__name__!r} has no attribute {attr!r}")
        state["_mkdata_deferred"] = False
        self.__spec__.loader.exec_module(self)
        return getattr(self, attr)


def _defer_unused_modules() -> dict[str, types.ModuleType]:
    """Register :data:`_DEFERRED_MODULES` as deferred modules before ``mediapipe`` is first
    imported: each runs in full at the first access to one of its names, so
    ``mp.solutions.drawing_utils.draw_landmarks`` works as before, and a process that only
    detects faces does not import matplotlib. Returns the modules registered by name; none when
    mediapipe is already imported or its files are not where the 0.10 wheels keep them."""
    import importlib.util
    from pathlib import Path

    if "mediapipe" in sys.modules:
        return {}
    top = importlib.util.find_spec("mediapipe")  # a top-level spec: imports nothing
    if top is None or not top.submodule_search_locations:
        return {}
    root = Path(next(iter(top.submodule_search_locations)))
    registered = {}
    for name, relative in _DEFERRED_MODULES.items():
        path = root / relative
        if name in sys.modules or not path.is_file():
            continue
        spec = importlib.util.spec_from_file_location(name, path)
        if spec is None or spec.loader is None:
            continue
        module = _DeferredModule(name)
        module.__spec__, module.__loader__, module.__file__ = spec, spec.loader, str(path)
        module.__package__ = name.rpartition(".")[0]
        module._mkdata_deferred = True
        sys.modules[name] = module
        registered[name] = module
    return registered


def mediapipe_solutions():
    """``mediapipe.python.solutions``, imported without the parts mkdata does not use."""
    deferred = _defer_unused_modules()
    from mediapipe.python import solutions

    for name, module in deferred.items():
        # the import system does not bind a module it found in sys.modules to its package
        parent, _, short = name.rpartition(".")
        if parent in sys.modules and short not in vars(sys.modules[parent]):
            setattr(sys.modules[parent], short, module)
    return solutions


def mediapipe_edges() -> set[tuple[int, int]]:
    """The FaceMesh tessellation as undirected edges (the wheel stores no triangle list)."""
    conn = mediapipe_solutions().face_mesh_connections
    return {tuple(sorted(e)) for e in conn.FACEMESH_TESSELATION}


def mediapipe_contours() -> dict[str, set[tuple[int, int]]]:
    """Named landmark contours that the wheel carries (lips, eyes, brows, face oval, nose,
    irises)."""
    conn = mediapipe_solutions().face_mesh_connections

    names = (
        "LIPS",
        "LEFT_EYE",
        "RIGHT_EYE",
        "LEFT_EYEBROW",
        "RIGHT_EYEBROW",
        "FACE_OVAL",
        "NOSE",
        "LEFT_IRIS",
        "RIGHT_IRIS",
    )
    return {name.lower(): {tuple(e) for e in getattr(conn, f"FACEMESH_{name}")} for name in names}


@contextlib.contextmanager
def native_stderr_silenced():
    """Send the C++ log lines MediaPipe/TFLite print on file descriptor 2 to /dev/null."""
    fd = 2  # the native libraries write to the process's file descriptor 2, whatever sys.stderr is
    try:
        sys.stderr.flush()
    except (AttributeError, ValueError, OSError):
        pass
    saved = os.dup(fd)
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, fd)
        yield
    finally:
        os.dup2(saved, fd)
        os.close(saved)
        os.close(devnull)
