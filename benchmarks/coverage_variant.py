"""A copy of a coverage checkpoint (``mkdata train coverage``) with other extraction settings, so
that one trained network is measured with each source of the lips' coverage without training it
again.

Usage: python benchmarks/coverage_variant.py COVERAGE.pt --lips network -o COVERAGE-network.pt

``--lips``: ``agree`` (the default of ``mkdata train coverage``), ``prior`` or ``network`` (see
:class:`mkdata.makeup.coverage.CoverageSettings`). The network's weights are copied unchanged.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("checkpoint", type=Path)
    parser.add_argument("--lips", required=True)
    parser.add_argument("-o", "--out", type=Path, required=True)
    args = parser.parse_args()
    from mkdata.io.checkpoints import read_checkpoint, save_checkpoint
    from mkdata.makeup.coverage import CoverageExtractor

    state = read_checkpoint(args.checkpoint, what="coverage checkpoint")
    CoverageExtractor(state, lips=args.lips)  # refuses anything but a coverage checkpoint
    state["settings"] = {**state["settings"], "lips": args.lips}
    save_checkpoint(args.out, state)
    print(f"{args.out}: {args.checkpoint.name} with lips {args.lips!r}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
