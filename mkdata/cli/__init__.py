"""The ``mkdata`` command line (typer + rich), one module per command group.

Each command parses its arguments and calls the library (mkdata.*); it reports bad input as
one line, ``mkdata: error: FILE: reason``, and exits with status 2; nothing already written is
removed or left half-written.
"""

from __future__ import annotations

import importlib
import sys

from mkdata.cli.common import app, console

#: the command groups, in the order of ``mkdata --help``; importing a module registers its commands
GROUPS = ("portrait", "dataset", "model", "apps", "train", "eval", "layout")
for _group in GROUPS:
    importlib.import_module(f"mkdata.cli.{_group}")

__all__ = ["app", "main"]


def main() -> None:
    """Console-script entry point."""
    from mkdata.runtime import keep_freed_memory

    keep_freed_memory()
    try:
        app()
    except KeyboardInterrupt:
        console.print("[red]interrupted[/]")
        sys.exit(130)


if __name__ == "__main__":
    main()
