"""A restricted unpickler for FLAME's pickles (``generic_model.pkl``, ``FLAME_masks.pkl``,
landmark embeddings saved by ``np.save`` of a dict).

FLAME's pickles hold NumPy arrays, SciPy sparse matrices and chumpy arrays. Unpickling them with
:mod:`pickle` would import chumpy (unmaintained, broken on current NumPy) and, like any pickle,
could run arbitrary code. :class:`FlameUnpickler` resolves only an allow-list of globals: NumPy's
array reconstruction, the SciPy sparse matrix classes (rebuilt from their arrays, never their
code), and the chumpy classes, which are mapped to a stand-in that keeps only their value as a
NumPy array. Any other global (``os.system``, ``builtins.eval``, ...) raises
:class:`~mkdata.errors.ConfigError`.
"""

from __future__ import annotations

import io
import pickle
from pathlib import Path

import numpy as np

from mkdata.errors import ConfigError


class ChumpyStandIn:
    """What a pickled chumpy object becomes: its state, and its value as ``array``."""

    def __init__(self, *args, **kwargs) -> None:
        self.state = {}

    def __setstate__(self, state) -> None:
        self.state = state if isinstance(state, dict) else {"x": state}

    @property
    def array(self) -> np.ndarray:
        for key in ("x", "r", "a"):
            value = self.state.get(key)
            if value is not None:
                return np.asarray(value.array if isinstance(value, ChumpyStandIn) else value)
        raise ConfigError("a chumpy object in the pickle has no array value")


class SparseStandIn:
    """A SciPy sparse matrix rebuilt from its pickled arrays (csc, csr or coo)."""

    def __init__(self, *args, **kwargs) -> None:
        self.state = {}
        self.format = kwargs.get("format", "csc")

    def __setstate__(self, state) -> None:
        self.state = dict(state)

    def toarray(self) -> np.ndarray:
        import scipy.sparse as sp

        s = self.state
        shape = tuple(s.get("_shape") or s.get("shape"))
        fmt = s.get("format", self.format)
        if fmt in ("csc", "csr"):
            cls = sp.csc_matrix if fmt == "csc" else sp.csr_matrix
            return cls(
                (np.asarray(s["data"]), np.asarray(s["indices"]), np.asarray(s["indptr"])),
                shape=shape,
            ).toarray()
        if fmt == "coo":
            return sp.coo_matrix(
                (np.asarray(s["data"]), (np.asarray(s["row"]), np.asarray(s["col"]))), shape=shape
            ).toarray()
        raise ConfigError(f"unsupported sparse format {fmt!r} in the pickle")


def _sparse(fmt: str):
    return type(
        f"{fmt}_matrix",
        (SparseStandIn,),
        {"format": fmt, "__init__": lambda self, *a, **k: SparseStandIn.__init__(self, format=fmt)},
    )


_NUMPY = {
    ("numpy.core.multiarray", "_reconstruct"),
    ("numpy._core.multiarray", "_reconstruct"),
    ("numpy", "ndarray"),
    ("numpy", "dtype"),
    ("numpy.core.multiarray", "scalar"),
    ("numpy._core.multiarray", "scalar"),
}
_SPARSE = {}
for module in (
    "scipy.sparse.csc",
    "scipy.sparse._csc",
    "scipy.sparse.csr",
    "scipy.sparse._csr",
    "scipy.sparse.coo",
    "scipy.sparse._coo",
):
    fmt = module.rsplit(".", 1)[-1].lstrip("_")
    _SPARSE[(module, f"{fmt}_matrix")] = _sparse(fmt)
_SAFE_BUILTINS = {
    ("copy_reg", "_reconstructor"),
    ("copyreg", "_reconstructor"),
    ("builtins", "object"),
    ("__builtin__", "object"),
    ("builtins", "set"),
    ("builtins", "frozenset"),
    ("builtins", "slice"),
    ("collections", "OrderedDict"),
    ("_codecs", "encode"),
    ("builtins", "bytes"),
    ("builtins", "bytearray"),
}


class FlameUnpickler(pickle.Unpickler):
    """Unpickler that resolves only the globals FLAME's files need (see the module docstring)."""

    def __init__(self, file, *, source: str = "<pickle>") -> None:
        super().__init__(file, encoding="latin1")
        self.source = source

    def find_class(self, module: str, name: str):
        module = {"__builtin__": "builtins", "copy_reg": "copyreg"}.get(module, module)
        if (module, name) in _NUMPY:
            import numpy.core.multiarray as multiarray

            if name == "_reconstruct":
                return multiarray._reconstruct
            if name == "scalar":
                return multiarray.scalar
            return getattr(np, name)
        if (module, name) in _SPARSE:
            return _SPARSE[(module, name)]
        if module.split(".")[0] == "chumpy":
            return ChumpyStandIn
        if (module, name) in _SAFE_BUILTINS:
            import codecs
            import collections
            import copyreg

            return {
                "_reconstructor": copyreg._reconstructor,
                "object": object,
                "set": set,
                "frozenset": frozenset,
                "slice": slice,
                "OrderedDict": collections.OrderedDict,
                "encode": codecs.encode,
                "bytes": bytes,
                "bytearray": bytearray,
            }[name]
        raise ConfigError(
            f"refused to unpickle the global {module}.{name} (not a FLAME data type)", self.source
        )


def plain(value):
    """Stand-ins replaced by NumPy arrays, recursively through dicts, lists and tuples."""
    if isinstance(value, ChumpyStandIn):
        return value.array
    if isinstance(value, SparseStandIn):
        return value.toarray()
    if isinstance(value, dict):
        return {k: plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return type(value)(plain(v) for v in value)
    if isinstance(value, np.ndarray) and value.dtype == object:
        if value.shape == ():
            return plain(value.item())
        return np.array([plain(v) for v in value.reshape(-1)], dtype=object).reshape(value.shape)
    return value


def load_pickle(path: str | Path):
    """Load a FLAME pickle safely; chumpy and sparse values come back as NumPy arrays."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError("no such file", path)
    try:
        with open(path, "rb") as handle:
            return plain(FlameUnpickler(handle, source=str(path)).load())
    except ConfigError:
        raise
    except Exception as exc:  # noqa: BLE001 - any malformed pickle is a bad input file
        raise ConfigError(
            f"not a readable FLAME pickle ({type(exc).__name__}: {exc})", path
        ) from exc


def load_npy_object(path: str | Path):
    """An ``.npy`` holding a pickled object (``np.save`` of a dict), read with the restricted
    unpickler instead of ``np.load(allow_pickle=True)``."""
    path = Path(path)
    try:
        with open(path, "rb") as handle:
            version = np.lib.format.read_magic(handle)
            header = np.lib.format._read_array_header(handle, version)  # noqa: SLF001 - public twin is per-version
            if header[2] != np.dtype(object):
                handle.seek(0)
                return np.load(handle, allow_pickle=False)
            return plain(FlameUnpickler(io.BytesIO(handle.read()), source=str(path)).load())
    except ConfigError:
        raise
    except Exception as exc:  # noqa: BLE001
        raise ConfigError(f"not a readable .npy file ({type(exc).__name__}: {exc})", path) from exc
