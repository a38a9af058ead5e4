"""Two ``mkdata run`` of one portrait at once against one alone: the wall time of each, and the
ratio (both done / one alone; 2.0 is a fair share of the machine, the target is <= 2.3).

With ``--baseline SRC`` the same is measured, in the same run, for another checkout of mkdata
(e.g. a ``git worktree`` of an older commit), run from that source tree with this interpreter.

Usage: python benchmarks/bench_concurrency.py [--image IMG] [--pipeline preview] [--repeats 3]
       [--baseline SRC] [--out FILE.json]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def _command(source: Path, image: Path, out: Path, pipeline: str) -> list[str]:
    return [
        sys.executable,
        "-m",
        "mkdata",
        "run",
        str(image),
        "-o",
        str(out),
        "--pipeline",
        pipeline,
    ]


def _env(source: Path) -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(source)
    env.pop("OMP_WAIT_POLICY", None)  # each version decides for itself
    return env


def measure(source: Path, image: Path, pipeline: str, work: Path) -> dict:
    """Seconds of one run alone, and of two started together (until both are done)."""
    start = time.perf_counter()
    subprocess.run(
        _command(source, image, work / "alone", pipeline),
        env=_env(source),
        check=True,
        capture_output=True,
        cwd=source,
    )
    alone = time.perf_counter() - start
    start = time.perf_counter()
    procs = [
        subprocess.Popen(
            _command(source, image, work / f"pair{i}", pipeline),
            env=_env(source),
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            cwd=source,
        )
        for i in range(2)
    ]
    ends = []
    for proc in procs:
        if proc.wait() != 0:
            raise SystemExit(f"mkdata run failed in {source}")
        ends.append(time.perf_counter() - start)
    return {"alone_s": alone, "pair_s": max(ends), "ratio": max(ends) / alone}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--image", type=Path, default=None)
    parser.add_argument("--pipeline", default="preview")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--baseline", type=Path, default=None, help="another mkdata source tree")
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()
    sys.path.insert(0, str(REPO / "benchmarks"))
    from run import machine, write_json

    from mkdata.demo import demo_portraits

    image = args.image or demo_portraits()["grace_hopper"]
    versions = {"current": REPO} | ({"baseline": args.baseline.resolve()} if args.baseline else {})
    runs = {name: [] for name in versions}
    with tempfile.TemporaryDirectory() as tmp:
        for repeat in range(args.repeats):  # interleaved, so a drift of the machine hits both
            for name, source in versions.items():
                work = Path(tmp) / f"{name}-{repeat}"
                work.mkdir()
                runs[name].append(measure(source, image, args.pipeline, work))
                print(name, repeat, {k: round(v, 2) for k, v in runs[name][-1].items()}, flush=True)
    result = {
        "benchmark": "concurrency",
        "command": " ".join([Path(sys.executable).name, *sys.argv]),
        "machine": machine("cpu"),
        "image": str(image),
        "pipeline": args.pipeline,
        "versions": {name: str(source) for name, source in versions.items()},
        "runs": runs,
        "median": {
            name: {key: statistics.median(r[key] for r in rows) for key in rows[0]}
            for name, rows in runs.items()
        },
    }
    write_json(result, args.out, indent=2)
    print(json.dumps(result["median"], indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
