"""Images per hour of ``mkdata build --executor ray`` into an S3 server, on a simulated cluster
(``ray.cluster_utils.Cluster``: a head without CPUs and 1 or 2 worker nodes of one CPU each, all
on this machine), so the scaling from one worker node to two is measured side by side.

The S3 server is moto's server mode on 127.0.0.1. Each run builds the same images into a fresh
prefix; the time is the build's (Ray's task workers start inside it, as on a real cluster).

Usage: python benchmarks/bench_cluster.py [--source DIR] [--limit 16] [--pipeline preview]
       [--nodes 1 2] [--out FILE.json]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import socket
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared" / "data"


def _free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--source", type=Path, default=SHARED / "mt-sample" / "images" / "makeup")
    parser.add_argument("--limit", type=int, default=16)
    parser.add_argument("--pipeline", default="preview")
    parser.add_argument("--nodes", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()
    sys.path.insert(0, str(REPO / "benchmarks"))
    import ray
    import s3fs
    from moto.server import ThreadedMotoServer
    from ray.cluster_utils import Cluster
    from run import machine, write_json

    from mkdata.dataset import build_dataset

    images = sorted(p for p in args.source.rglob("*") if p.suffix.lower() in (".png", ".jpg"))
    images = images[: args.limit]
    work = Path(tempfile.mkdtemp(prefix="mkdata-bench-cluster-"))
    source = work / "source"
    source.mkdir()
    for path in images:
        shutil.copyfile(path, source / path.name)
    port = _free_port()
    server = ThreadedMotoServer(ip_address="127.0.0.1", port=port, verbose=False)
    server.start()
    endpoint = f"http://127.0.0.1:{port}"
    os.environ.update(
        AWS_ACCESS_KEY_ID="bench",
        AWS_SECRET_ACCESS_KEY="bench",
        AWS_DEFAULT_REGION="us-east-1",
        AWS_ENDPOINT_URL=endpoint,
    )
    s3fs.S3FileSystem(client_kwargs={"endpoint_url": endpoint}).mkdir("bench")
    runs = []
    try:
        for nodes in args.nodes:
            cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 0})
            for _ in range(nodes):
                cluster.add_node(num_cpus=1)
            cluster.wait_for_nodes()
            url = f"s3://bench/nodes-{nodes}-{time.time_ns()}"
            start = time.perf_counter()
            summary = build_dataset(
                source,
                url,
                pipeline=args.pipeline,
                executor="ray",
                ray_address=cluster.address,
                workers=nodes,
                extractor="prior",
                threads=1,  # each simulated node has one CPU (they share this machine's cores)
            )
            wall = time.perf_counter() - start
            ray.shutdown()
            cluster.shutdown()
            runs.append(
                {
                    "worker_nodes": nodes,
                    "cpus_per_node": 1,
                    "built": summary.built,
                    "ok": summary.ok,
                    "wall_s": wall,
                    "images_per_hour": summary.built / wall * 3600,
                }
            )
            print(runs[-1], flush=True)
    finally:
        server.stop()
        shutil.rmtree(work, ignore_errors=True)
    result = {
        "benchmark": "cluster",
        "command": " ".join([Path(sys.executable).name, *sys.argv]),
        "machine": machine("cpu"),
        "pipeline": args.pipeline,
        "images": [str(p) for p in images],
        "runs": runs,
    }
    if len(runs) >= 2:
        result["scaling"] = runs[-1]["images_per_hour"] / runs[0]["images_per_hour"]
    write_json(result, args.out, indent=2)
    print(json.dumps({k: v for k, v in result.items() if k in ("runs", "scaling")}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
