"""One ``mkdata run`` of a large photo: wall time and peak memory.

The photo is grace_hopper.jpg (public domain, shipped with matplotlib) resized with Lanczos to
``--width`` x ``--height`` (default 5120 x 6000, 30.7 megapixels: a DSLR portrait, its face about
1,800 px wide), written as a JPEG of quality 92 in a temporary folder. With ``--baseline SRC``
the same run is measured, in the same benchmark run, for another checkout of mkdata (e.g. a
``git worktree`` of an older commit).

Usage: python benchmarks/bench_large_photo.py [--width 5120] [--height 6000] [--pipeline preview]
       [--baseline SRC] [--out FILE.json]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]

# peak resident memory of the child, from the kernel (Linux: kilobytes)
_PEAK = "import resource, subprocess, sys; subprocess.run(sys.argv[1:], check=True, "
_PEAK += "capture_output=True); print(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss)"


def measure(source: Path, image: Path, pipeline: str, out: Path) -> dict:
    env = dict(os.environ, PYTHONPATH=str(source))
    command = [sys.executable, "-m", "mkdata", "run", str(image), "-o", str(out)]
    command += ["--pipeline", pipeline]
    start = time.perf_counter()
    done = subprocess.run(
        [sys.executable, "-c", _PEAK, *command],
        env=env,
        cwd=source,
        check=True,
        capture_output=True,
        text=True,
    )
    return {
        "wall_s": round(time.perf_counter() - start, 2),
        "peak_rss_gib": round(int(done.stdout.split()[-1]) / 2**20, 2),
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--width", type=int, default=5120)
    parser.add_argument("--height", type=int, default=6000)
    parser.add_argument("--pipeline", default="preview")
    parser.add_argument("--baseline", type=Path, default=None)
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()
    import matplotlib.cbook
    from PIL import Image

    sys.path.insert(0, str(REPO / "benchmarks"))
    from run import machine, write_json

    trees = {"current": REPO}
    if args.baseline:
        trees["baseline"] = args.baseline.resolve()
    results = {}
    with tempfile.TemporaryDirectory() as tmp:
        photo = Path(tmp) / "large.jpg"
        source = Image.open(matplotlib.cbook.get_sample_data("grace_hopper.jpg", asfileobj=False))
        source.resize((args.width, args.height), Image.Resampling.LANCZOS).save(photo, quality=92)
        for name, tree in trees.items():
            results[name] = measure(tree, photo, args.pipeline, Path(tmp) / f"run-{name}")
            print(name, results[name], flush=True)
    result = {
        "benchmark": "large_photo",
        "command": " ".join([Path(sys.executable).name, *sys.argv]),
        "machine": machine("cpu"),
        "photo": {"width": args.width, "height": args.height, "pipeline": args.pipeline},
        "trees": {name: str(tree) for name, tree in trees.items()},
        "results": results,
    }
    text = write_json(result, args.out, indent=2)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
