"""Checkpoint files of mkdata's learned parts: read without running code, written atomically."""

from __future__ import annotations

import os
import pickle
import tempfile
from pathlib import Path

import torch

from mkdata.errors import ConfigError
from mkdata.io.files import default_file_mode


def read_checkpoint(path: str | Path, device: str = "cpu", what: str = "checkpoint") -> dict:
    """A checkpoint read with ``weights_only=True``: tensors and plain containers only, so a
    file that carries code (a pickle payload) is refused before anything in it runs. ``what``
    names the kind of file in the errors."""
    path = Path(path)
    try:
        state = torch.load(path, map_location=device, weights_only=True)
    except pickle.UnpicklingError:
        raise ConfigError(
            f"cannot load {what}: it holds objects other than tensors and plain data "
            "(refused unread: mkdata loads checkpoints with weights_only=True)",
            path,
        ) from None
    except Exception as exc:  # noqa: BLE001 - any unreadable file is an input error
        reason = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise ConfigError(f"cannot load {what} ({reason[:200]})", path) from None
    if not isinstance(state, dict):
        raise ConfigError(f"not an mkdata {what}", path)
    bad = next(_non_finite(state), None)
    if bad is not None:
        # a network with NaN or infinite weights puts NaN into every layer it touches
        raise ConfigError(f"cannot use {what}: {bad} holds NaN or infinite values", path)
    return state


def _non_finite(value, name: str = ""):
    """The names of the floating-point tensors in ``value`` (nested dicts, lists, tuples) that
    hold a NaN or an infinity."""
    if isinstance(value, torch.Tensor):
        if value.is_floating_point() and not bool(torch.isfinite(value).all()):
            yield name or "the tensor"
    elif isinstance(value, dict):
        for key, item in value.items():
            yield from _non_finite(item, f"{name}[{key!r}]" if name else str(key))
    elif isinstance(value, (list, tuple)):
        for i, item in enumerate(value):
            yield from _non_finite(item, f"{name}[{i}]" if name else f"item {i}")


def save_checkpoint(path: str | Path, state: dict) -> Path:
    """Atomic save: a half-written checkpoint never replaces a good one."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    os.fchmod(fd, default_file_mode())
    os.close(fd)
    try:
        torch.save(state, tmp)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return path
