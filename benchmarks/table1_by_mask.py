"""Table 1 (refined render against the portrait, sRGB, image skin) of a built dataset, split by
where each sample's image mask came from: a label map, or the mesh alone (no segmentation).

Usage: python benchmarks/table1_by_mask.py DATASET [DATASET ...]
"""

from __future__ import annotations

import json
import statistics
import sys


def main(argv: list[str]) -> int:
    from mkdata.dataset.catalog import read_catalog

    out = {}
    for dataset in argv:
        frame = read_catalog(dataset, "status == 'ok'")
        has_labels = frame["mask_path"].notna() & (frame["mask_path"].astype(str) != "")
        out[dataset] = {
            name: {"n": int(len(part)), "recon_rmse_median": statistics.median(part["recon_rmse"]),
                   "recon_ssim_median": statistics.median(part["recon_ssim"])}
            for name, part in (("label_map", frame[has_labels]), ("mesh_mask", frame[~has_labels])) if len(part)
        }
    print(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
