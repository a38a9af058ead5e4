"""The prior extractor's lip test, fitted on one collection and measured on the others.

The lip test calls the lips made up when the Mahalanobis distance of their median log(D / B_p)
from that of bare lips passes the midpoint of ``lip_test_low`` and ``lip_test_high``. This reads
the runs that ``mkdata eval removal`` leaves in its cases folders (``NAME-bare``: a bare face,
``NAME-look*``: the same face with a painted look) and, optionally, the made-up faces of built
datasets (real lipstick), computes the distance two ways:

- ``whole``: over all the lip texels the photo showed (the test before ``lip_halves``);
- ``halves``: the smaller of the left and the right half's distances (``lip_halves``, the
  default): a lipstick covers both halves, while a half seen at a grazing angle or sampled from
  the wrong pixels moves only its own;

and for each midpoint of a grid counts, per collection, the bare faces whose lips the test calls
made up and the painted and real lipsticks it finds. For each way the midpoint is fitted on the
collection named by ``--fit`` (the smallest midpoint at which none of its bare faces is called
made up: the false-makeup target holds for every bare face, and under it the most painted
lipsticks are found) and the counts at that midpoint are the held-out figures for the others.

Usage: python benchmarks/lip_test.py --cases NAME=CASES [...] [--real NAME=DATASET ...]
       [--natural NAME=NATURAL.json ...] --fit NAME [--out bench-results/lip_test.json]

``--natural`` gives a collection the natural colours of ``mkdata train prior`` instead of the
shipped ones (measured on mt-sample's bare faces): with ladn-sample's for mt-sample, mt-sample's
distances are held out too, and the midpoint can be fitted there for the reverse split.
(``CASES`` the ``r-cases/`` folder of ``mkdata eval removal FOLDER --pipeline preview -o r.json``.)
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "benchmarks"))

from run import machine, write_json  # noqa: E402

#: midpoints tried (the test's width, high - low, stays 1)
MIDPOINTS = tuple(round(3.0 + 0.25 * i, 2) for i in range(9))


def _named(values: list[str]) -> dict[str, Path]:
    out = {}
    for value in values:
        name, _, path = value.partition("=")
        if not path:
            raise SystemExit(f"expected NAME=PATH, got {value!r}")
        out[name] = Path(path)
    return out


def _runs(cases: Path):
    for run in sorted(cases.iterdir()):
        if (run / "materials.exr").exists():
            kind = "bare" if run.name.endswith("-bare") else "painted"
            yield run.name, kind, run / "materials.exr"


def _real(dataset: Path):
    import pandas as pd

    frame = pd.read_parquet(dataset / "catalog")
    for _, row in frame[(frame.label == "makeup") & (frame.status == "ok")].iterrows():
        yield row.id, "real", dataset / row.exr_path


def distances(items, extractor) -> list[dict]:
    """Per run, the whole-lip distance and the halves' (as the extractor computes them)."""
    import torch

    from mkdata.io.exr import read_exr
    from mkdata.uv.layout import load_layout, rasterize_layout

    rasters: dict = {}
    rows = []
    for name, kind, path in items:
        layers = read_exr(path).layers
        albedo = torch.from_numpy(layers["albedo"]).permute(2, 0, 1).float()
        visibility = torch.from_numpy(layers["visibility"])[..., 0].float()
        n = albedo.shape[-1]
        if n not in rasters:
            rasters[n] = rasterize_layout(load_layout(), n)
        raster = rasters[n]
        prior, _ = extractor.bare_prior(albedo, raster)
        whole = extractor.lip_distance(albedo, prior, raster, visibility, halves=False)
        halves = extractor.lip_distance(albedo, prior, raster, visibility, halves=True)
        rows.append({"run": name, "kind": kind, "whole": float(whole), "halves": float(halves)})
    return rows


def counts(rows: list[dict], way: str, midpoint: float) -> dict:
    out = {}
    for kind in ("bare", "painted", "real"):
        values = [r[way] for r in rows if r["kind"] == kind]
        if values:
            out[kind] = {"n": len(values), "called": sum(v > midpoint for v in values)}
    return out


def fitted_midpoint(rows: list[dict], way: str) -> float:
    """The smallest midpoint at which the test calls none of the collection's bare faces made
    up (so the most painted lipsticks found under that constraint); the largest tried if none
    does."""
    clean = [m for m in MIDPOINTS if counts(rows, way, m)["bare"]["called"] == 0]
    return min(clean) if clean else max(MIDPOINTS)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cases", nargs="+", required=True, help="NAME=CASES folders")
    parser.add_argument("--real", nargs="*", default=[], help="NAME=DATASET built datasets")
    parser.add_argument(
        "--natural", nargs="*", default=[], help="NAME=NATURAL.json natural colours"
    )
    parser.add_argument("--fit", required=True, help="the collection the midpoint is fitted on")
    parser.add_argument("--out", type=Path, default=Path("bench-results/lip_test.json"))
    args = parser.parse_args()
    from mkdata.makeup.natural_colours import NaturalColours
    from mkdata.makeup.prior_extractor import PriorExtractor

    cases, real, natural = _named(args.cases), _named(args.real), _named(args.natural)
    if args.fit not in cases:
        raise SystemExit(f"--fit {args.fit!r} is not one of --cases")
    extractors = {
        name: PriorExtractor(natural=NaturalColours.load(natural[name]))
        if name in natural
        else PriorExtractor()
        for name in {*cases, *real}
    }
    rows = {name: distances(_runs(path), extractors[name]) for name, path in cases.items()}
    for name, path in real.items():
        rows.setdefault(name, []).extend(distances(_real(path), extractors[name]))
    result: dict = {
        "benchmark": "lip_test",
        "command": "python benchmarks/lip_test.py " + " ".join(sys.argv[1:]),
        "machine": machine("cpu"),
        "fit": args.fit,
        "natural": {name: str(path) for name, path in natural.items()},
        "midpoints": list(MIDPOINTS),
        "ways": {},
        "runs": rows,
    }
    for way in ("whole", "halves"):
        midpoint = fitted_midpoint(rows[args.fit], way)
        grid = {name: {str(m): counts(r, way, m) for m in MIDPOINTS} for name, r in rows.items()}
        at_fit = {name: counts(r, way, midpoint) for name, r in rows.items()}
        result["ways"][way] = {"fitted_midpoint": midpoint, "at_fitted": at_fit, "grid": grid}
        print(f"{way}: midpoint {midpoint} fitted on {args.fit}")
        for name, c in at_fit.items():
            print(
                f"  {name:10s} "
                + "  ".join(f"{k} {v['called']}/{v['n']}" for k, v in c.items())
                + ("  (fitted here)" if name == args.fit else "")
            )
    write_json(result, args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
