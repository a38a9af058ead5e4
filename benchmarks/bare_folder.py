"""A folder of links to the portraits a list names, for ``mkdata train coverage`` and ``mkdata
eval removal`` (which take every image of a folder without an ``images/non-makeup/``).

    python benchmarks/bare_folder.py benchmarks/data/faces-256-bare.txt ../shared/data/faces-256 \
        -o bench-results/faces-256-bare

The list holds one file name a line, relative to SOURCE; ``#`` starts a comment. A name that is
not a file of SOURCE, or that leaves it, stops the script before anything is linked.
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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("list_file", type=Path)
    parser.add_argument("source", type=Path)
    parser.add_argument("-o", "--out", type=Path, required=True)
    args = parser.parse_args()
    paths = listed(args.list_file, args.source)
    args.out.mkdir(parents=True, exist_ok=True)
    for path in paths:
        link = args.out / path.name
        if link.is_symlink() and link.resolve() == path:
            continue
        link.symlink_to(path)
    print(f"{len(paths)} portraits linked in {args.out}")


if __name__ == "__main__":
    main()
