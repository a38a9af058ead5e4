"""The ``mkdata`` command line (typer + rich), one module per command group.

Each command parses its arguments and calls the library (mkdata.*); it reports bad input as
one line, ``mkdata: error: FILE: reason``, and exits with status 2; nothing already written is
removed or left half-written.
"""

from __future__ import annotations

import importlib
import inspect
import sys

from mkdata.cli.common import app

#: the command groups, in the order of ``mkdata --help``; importing a module registers its commands
GROUPS = ("portrait", "dataset", "model", "apps", "train", "eval", "layout")
for _group in GROUPS:
    importlib.import_module(f"mkdata.cli.{_group}")


def _one_line_summaries(typer_app) -> None:
    """Give every command a one-line summary for the command lists of ``--help``: the first
    paragraph of its docstring with its line breaks joined (rich help keeps a docstring's single
    line breaks, which broke the list's lines where the source wraps)."""
    for info in typer_app.registered_commands:
        doc = inspect.getdoc(info.callback) or ""
        if info.short_help is None and doc:
            info.short_help = " ".join(doc.split("\n\n")[0].split())
    for group in typer_app.registered_groups:
        _one_line_summaries(group.typer_instance)


_one_line_summaries(app)

__all__ = ["app", "main"]


def main() -> None:
    """Console-script entry point. Ctrl-C ends a command with status 130 and the word
    "interrupted" (typer turns the KeyboardInterrupt into a silent exit 130; a command that says
    more, as ``build`` does, sets ``common.INTERRUPTED``)."""
    from mkdata.cli import common
    from mkdata.runtime import keep_freed_memory

    keep_freed_memory()
    try:
        app()
    except KeyboardInterrupt:
        common.say_interrupted()
        sys.exit(130)
    except SystemExit as done:
        if done.code == 130:
            common.say_interrupted()
        raise


if __name__ == "__main__":
    main()
