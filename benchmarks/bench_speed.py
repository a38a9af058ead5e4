"""The build speed of this checkout against another (``--baseline SRC``, e.g. a ``git worktree``
of an older commit), measured side by side in one run: this checkout's
``benchmarks/bench_build.py`` with each tree's mkdata (``PYTHONPATH``), the two interleaved
(current first on even repeats, baseline first on odd ones, so a drift of the machine cancels).

Three cases (medians over the repeats):
- ``eg2023``: seconds per sample in one build worker (``--workers 1``), with its stages;
- ``eg2023-build``: images per hour of a whole eg2023 build with 2 workers (a build's default on
  this 2-core VM: one thread each);
- ``preview``: images per hour of a whole build with 2 workers.

Usage: python benchmarks/bench_speed.py --baseline SRC [--eg2023-limit 3] [--preview-limit 24]
       [--eg2023-build-limit 4] [--repeats 1] [--cases eg2023 eg2023-build preview]
       [--out FILE.json]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared" / "data"


def run_build(tree: Path, pipeline: str, workers: int, limit: int, out: Path) -> dict:
    env = dict(os.environ, PYTHONPATH=str(tree))
    command = [
        sys.executable,
        str(REPO / "benchmarks" / "bench_build.py"),
        "--sources",
        str(SHARED / "mt-sample"),
        "--pipeline",
        pipeline,
        "--workers",
        str(workers),
        "--limit",
        str(limit),
        "--executors",
        "local",
        "--out",
        str(out),
    ]
    subprocess.run(command, env=env, cwd=tree, check=True, capture_output=True)
    run = json.loads(out.read_text())["runs"][0]
    return {
        k: run.get(k)
        for k in ("built", "ok", "wall_s", "images_per_hour", "median_sample_s", "median_stage_s")
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--baseline", type=Path, required=True)
    parser.add_argument("--eg2023-limit", type=int, default=3)
    parser.add_argument("--eg2023-build-limit", type=int, default=4)
    parser.add_argument("--preview-limit", type=int, default=24)
    parser.add_argument("--repeats", type=int, default=1)
    parser.add_argument(
        "--cases",
        nargs="+",
        default=["eg2023", "preview"],
        choices=["eg2023", "eg2023-build", "preview"],
    )
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()
    sys.path.insert(0, str(REPO / "benchmarks"))
    from run import machine, write_json

    trees = {"current": REPO, "baseline": args.baseline.resolve()}
    cases = {
        "eg2023": ("eg2023", 1, args.eg2023_limit),
        "eg2023-build": ("eg2023", 2, args.eg2023_build_limit),
        "preview": ("preview", 2, args.preview_limit),
    }
    results = {case: {name: [] for name in trees} for case in args.cases}
    with tempfile.TemporaryDirectory() as tmp:
        for repeat in range(args.repeats):
            for case in args.cases:
                pipeline, workers, limit = cases[case]
                order = list(trees.items())
                for name, tree in order if repeat % 2 == 0 else order[::-1]:  # ABBA: no drift
                    out = Path(tmp) / f"{case}-{name}-{repeat}.json"
                    results[case][name].append(run_build(tree, pipeline, workers, limit, out))
                    print(case, name, results[case][name][-1], flush=True)
    summary = {}
    for case, by_tree in results.items():
        key = "median_sample_s" if case == "eg2023" else "images_per_hour"
        medians = {name: statistics.median(r[key] for r in rows) for name, rows in by_tree.items()}
        summary[case] = {
            "measure": key,
            **medians,
            "ratio": medians["current"] / medians["baseline"],
        }
    result = {
        "benchmark": "speed",
        "command": " ".join([Path(sys.executable).name, *sys.argv]),
        "machine": machine("cpu"),
        "trees": {name: str(tree) for name, tree in trees.items()},
        "results": results,
        "summary": summary,
    }
    write_json(result, args.out, indent=2)
    print(json.dumps(summary, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
