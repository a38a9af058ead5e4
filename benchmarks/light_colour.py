"""How much the fitted SH light changes colour across the face, and the Table 1 fit of the bare
runs, for the cases folders ``mkdata eval removal`` leaves (``CASES/NAME-{bare,lookK}/``).

The colour spread of one lighting is the largest difference, over the 8 directional SH bands and
the three channels, between a channel's band-to-DC ratio L_c,k / L_c,0 and the channels' mean
ratio: 0 for a light of one colour (``mkdata.shading.one_light_colour``), larger where the
shading changes colour with the normal. Reported for the coarse L_c^sh of every run (median, p90,
max); Table 1 (refined, image space, sRGB) as the mean RMSE and SSIM over the bare runs.

Usage: python benchmarks/light_colour.py CASES [CASES ...] [--out FILE.json]
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from pathlib import Path

import numpy as np


def colour_spread(sh) -> float:
    """Largest |L_c,k / L_c,0 - mean_c L_c,k / L_c,0| over k = 1..8 of a (3, 9) SH."""
    a = np.asarray(sh, dtype=float)
    ratio = a[:, 1:] / a[:, :1]
    return float(np.abs(ratio - ratio.mean(0)).max())


def summarise(cases: Path) -> dict:
    spreads = [
        colour_spread(json.loads(p.read_text())["sh_coarse"])
        for p in sorted(cases.glob("*/lighting.json"))
    ]
    table1 = [
        json.loads(p.read_text())["image_table1_srgb"]["refined"]
        for p in sorted(cases.glob("*-bare/metrics.json"))
    ]
    if not spreads or not table1:
        raise SystemExit(f"{cases}: no runs of mkdata eval removal here")
    return {
        "cases": str(cases),
        "runs": len(spreads),
        "coarse_colour_spread": {
            "median": statistics.median(spreads),
            "p90": float(np.percentile(spreads, 90)),
            "max": max(spreads),
        },
        "bare_runs": len(table1),
        "refined_table1_mean": {
            "rmse": statistics.fmean(t["rmse"] for t in table1),
            "ssim": statistics.fmean(t["ssim"] for t in table1),
        },
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("cases", nargs="+", type=Path)
    parser.add_argument("--out", type=Path)
    args = parser.parse_args()
    rows = [summarise(c) for c in args.cases]
    for r in rows:
        s, t = r["coarse_colour_spread"], r["refined_table1_mean"]
        print(
            f"{r['cases']}: {r['runs']} runs, colour spread median {s['median']:.3f} "
            f"p90 {s['p90']:.3f} max {s['max']:.3f}; {r['bare_runs']} bare runs, Table 1 "
            f"{t['rmse']:.4f} / {t['ssim']:.4f}"
        )
    if args.out:
        report = {"command": " ".join(["benchmarks/light_colour.py", *sys.argv[1:]]), "rows": rows}
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(report, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
