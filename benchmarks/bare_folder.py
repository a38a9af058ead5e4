"""A folder of links to the portraits a list names, for ``mkdata train coverage`` and ``mkdata
eval removal`` (which take every image of a folder without an ``images/non-makeup/``).

    python benchmarks/bare_folder.py benchmarks/data/faces-256-bare.txt ../shared/data/faces-256 \
        -o bench-results/faces-256-bare

The list holds one file name a line, relative to SOURCE; ``#`` starts a comment. A name that is
not a file of SOURCE, or that leaves it, two names with one file name, or a file of the output
folder that is not the link a name asks for, stops the script before anything is linked; a
rerun leaves the links it made as they are.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def listed(list_file: Path, source: Path) -> list[Path]:
    names = [line.split("#", 1)[0].strip() for line in list_file.read_text().splitlines()]
    root = source.resolve()
    paths = []
    for name in filter(None, names):
        path = (root / name).resolve()
        if root not in path.parents or not path.is_file():
            sys.exit(f"{list_file}: {name!r} is not a file of {source}")
        paths.append(path)
    return paths


def links(paths: list[Path], out: Path, list_file: Path) -> list[tuple[Path, Path]]:
    """(link, target) for each listed portrait not yet linked in ``out``."""
    todo, seen = [], {}
    for path in paths:
        if path.name in seen:
            sys.exit(f"{list_file}: {seen[path.name]} and {path} share the file name {path.name!r}")
        seen[path.name] = path
        link = out / path.name
        if link.is_symlink() and link.resolve() == path:
            continue
        if link.exists() or link.is_symlink():
            sys.exit(f"{link}: exists and is not a link to {path}")
        todo.append((link, path))
    return todo


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("list_file", type=Path)
    parser.add_argument("source", type=Path)
    parser.add_argument("-o", "--out", type=Path, required=True)
    args = parser.parse_args()
    paths = listed(args.list_file, args.source)
    todo = links(paths, args.out, args.list_file)
    args.out.mkdir(parents=True, exist_ok=True)
    for link, path in todo:
        link.symlink_to(path)
    print(f"{len(paths)} portraits linked in {args.out}")


if __name__ == "__main__":
    main()
