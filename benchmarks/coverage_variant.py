"""A copy of a coverage checkpoint (``mkdata train coverage``) with other extraction settings, so
that one trained network is measured with each source of the lips' coverage without training it
again.

Usage: python benchmarks/coverage_variant.py COVERAGE.pt [--lips network] [--bare prior]
       [--eyes network] [--subspace-from CASES] -o VARIANT.pt

``--lips``: ``agree`` (the default of ``mkdata train coverage``), ``prior`` or ``network`` (see
:class:`mkdata.makeup.coverage.CoverageSettings`). ``--bare``: ``mean`` (the default of
checkpoints with a removal head), ``network`` (the head alone) or ``prior``. ``--eyes``:
``union`` (the default: with the prior's eye test) or ``network`` (the network's alone).
``--subspace-from CASES``: give a checkpoint trained before checkpoints carried a bare-skin
subspace the one ``mkdata train coverage`` fits now, from the bare runs (``NAME-bare/``) of its
training work folder: the same faces, the same fit; several folders for a checkpoint trained on
several collections (``WORK/K-NAME/``). The network's weights are copied unchanged.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("checkpoint", type=Path)
    parser.add_argument("--lips", default=None)
    parser.add_argument("--bare", default=None)
    parser.add_argument("--eyes", default=None)
    parser.add_argument("--subspace-from", type=Path, nargs="+", default=None)
    parser.add_argument("-o", "--out", type=Path, required=True)
    args = parser.parse_args()
    from mkdata.io.checkpoints import read_checkpoint, save_checkpoint
    from mkdata.makeup.coverage import CoverageExtractor

    state = read_checkpoint(args.checkpoint, what="coverage checkpoint")
    # refuses what it cannot run
    CoverageExtractor(state, lips=args.lips, bare=args.bare, eyes=args.eyes)
    if args.lips is not None:
        state["settings"] = {**state["settings"], "lips": args.lips}
    if args.bare is not None:
        state["settings"] = {**state["settings"], "bare": args.bare}
    if args.eyes is not None:
        state["settings"] = {**state["settings"], "eyes": args.eyes}
    if args.subspace_from is not None:
        subspace = _subspace_from(args.subspace_from, str(state["uv_layout"]))
        state["bare_subspace"] = subspace.to_dict()
        state["about"] = {
            **state.get("about", {}),
            "bare_subspace": f"{len(subspace.basis)} components of {subspace.name}",
        }
    save_checkpoint(args.out, state)
    variant = CoverageExtractor(args.out)  # it reads back
    print(
        f"{args.out}: {args.checkpoint.name} with lips {state['settings'].get('lips')!r}, "
        f"eyes {variant.settings.eyes!r}, "
        f"bare skin from {variant.settings.bare!r}, "
        f"bare-skin subspace: {state.get('about', {}).get('bare_subspace', 'none')}"
    )
    return 0


def _subspace_from(folders: list[Path], uv_layout: str):
    import torch

    from mkdata.apps.portrait import load_portrait
    from mkdata.makeup.coverage_training import CoverageExample, _bare_subspace_of

    examples = []
    runs = [run for cases in folders for run in sorted(cases.glob("*-bare"))]
    for run in runs:
        if (run / "materials.exr").is_file():
            portrait = load_portrait(run, require_makeup=False)
            albedo = portrait.layer("albedo")
            examples.append(
                CoverageExample(
                    albedo,
                    portrait.layer("visibility")[0],
                    torch.zeros_like(albedo),
                    f"{run.parent.name}/{run.name.removesuffix('-bare')}",
                    False,
                )
            )
    if not examples:
        raise SystemExit(f"{' '.join(map(str, folders))}: no NAME-bare/ runs")
    subspace = _bare_subspace_of(examples, portrait.raster)
    if subspace is None or subspace.uv_layout != uv_layout:
        raise SystemExit("too few bare faces, or another UV layout")
    return subspace


if __name__ == "__main__":
    sys.exit(main())
