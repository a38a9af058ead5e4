"""Recall of the prior extractor on real bare albedos: put the README looks
(scripts/make_readme_figures.py) on cached preview albedos of the shared non-makeup faces and
report, per evidence threshold, the estimated lip coverage over the true one (median) next to
the false makeup on the bare faces.

Usage: python benchmarks/eval_prior_recall.py   (run benchmarks/eval_false_makeup.py first: it
fills the albedo cache in bench-results/cache)
"""

from __future__ import annotations

import json
import statistics
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))

import eval_false_makeup  # noqa: E402
from make_readme_figures import LOOKS  # noqa: E402

from mkdata.makeup.prior_extractor import PriorExtractor, PriorExtractorSettings  # noqa: E402
from mkdata.makeup.synthetic import apply_makeup  # noqa: E402
from mkdata.uv.layout import load_layout, rasterize_layout  # noqa: E402


def main() -> int:
    items = eval_false_makeup.albedos("preview", Path("bench-results/cache"))
    raster = rasterize_layout(load_layout(), items[0][1].shape[-1])
    skin, lips = raster.masks["skin"], raster.masks["lips"]
    bases = [a for _, a in items[::6]]
    rows = []
    for low, high in ((8, 16), (6, 12), (5, 10)):
        extractor = PriorExtractor(PriorExtractorSettings(noise_low=low, noise_high=high))
        false = [float((1 - extractor.extract(a, raster).alpha[0])[skin].mean()) for _, a in items]
        recall = []
        for base in bases:
            for look in LOOKS.values():
                made = apply_makeup(base, look, raster)
                out = extractor.extract(made.albedo, raster)
                recall.append(float((1 - out.alpha[0])[lips].mean() / (1 - made.alpha[0])[lips].mean()))
        rows.append({"thresholds": [low, high], "lip_recall_median": statistics.median(recall),
                     "false_makeup_max": max(false), "share_false_at_most_0.02": float(np.mean([v <= 0.02 for v in false]))})
    print(json.dumps({"command": " ".join(sys.argv), "n_bases": len(bases), "n_faces": len(items), "rows": rows}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
