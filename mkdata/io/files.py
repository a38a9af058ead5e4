"""Small file-system helpers shared by the writers."""

from __future__ import annotations

import os


def default_file_mode() -> int:
    """The mode an ordinary ``open(path, "w")`` gives a new file under the process's umask
    (``tempfile.mkstemp`` creates 0600 files, which a dataset shared with a group cannot read)."""
    mask = os.umask(0)
    os.umask(mask)
    return 0o666 & ~mask
