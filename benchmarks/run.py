"""mkdata benchmarks: JSON out, medians of several runs, the machine described.

Usage: python benchmarks/run.py [--out DIR] [--repeats N] [--device cpu|cuda] [--only NAME]
Writes DIR/<name>.json per benchmark and prints a summary table.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import torch

from mkdata.runtime import allocator_setting, keep_freed_memory

sys.path.insert(0, str(Path(__file__).resolve().parent))


def speed_probe() -> dict:
    """How fast this machine is at the kinds of work the benchmarks do, so that figures taken on
    different (virtual) machines can be compared: interpreter speed, the cost of one small torch
    operation, one-thread matrix products and memory copies. About a second."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        start = time.perf_counter()
        total = 0
        for i in range(1_000_000):
            total += i
        loop = time.perf_counter() - start
        small = torch.ones(4)
        start = time.perf_counter()
        for _ in range(20_000):
            small.add(1.0)
        op = (time.perf_counter() - start) / 20_000
        a = torch.randn(1024, 1024)
        a @ a
        start = time.perf_counter()
        for _ in range(5):
            a @ a
        gflops = 5 * 2 * 1024**3 / (time.perf_counter() - start) / 1e9
        src = torch.empty(16 * 1024 * 1024)
        dst = torch.empty_like(src)
        dst.copy_(src)
        start = time.perf_counter()
        for _ in range(10):
            dst.copy_(src)
        copy = 10 * 2 * src.numel() * 4 / (time.perf_counter() - start) / 1e9
    finally:
        torch.set_num_threads(threads)
    return {
        "python_loop_1M_s": loop,
        "small_torch_op_us": op * 1e6,
        "matmul_1024_gflops_1thread": gflops,
        "copy_gb_s_1thread": copy,
    }


def write_json(result: dict, out: Path | None, indent: int = 2) -> str:
    """``result`` as JSON text, also written to ``out`` (its folder made) when given."""
    text = json.dumps(result, indent=indent)
    if out:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(text)
    return text


def machine(device: str) -> dict:
    info = {
        "platform": platform.platform(),
        "python": platform.python_version(),
        "cpu_count": os.cpu_count(),
        "torch": torch.__version__,
        "torch_threads": torch.get_num_threads(),
        "device": device,
        "allocator": allocator_setting(),
        "speed_probe": speed_probe(),
    }
    if device.startswith("cuda") and torch.cuda.is_available():
        info["gpu"] = torch.cuda.get_device_name(0)
    return info


def timed(fn, repeats: int, warmup: int = 1, sync=None) -> dict:
    for _ in range(warmup):
        fn()
    seconds = []
    for _ in range(repeats):
        if sync:
            sync()
        start = time.perf_counter()
        fn()
        if sync:
            sync()
        seconds.append(time.perf_counter() - start)
    return {
        "median_s": statistics.median(seconds),
        "min_s": min(seconds),
        "max_s": max(seconds),
        "runs": len(seconds),
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("bench-results"))
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--only", default=None)
    parser.add_argument(
        "--default-allocator",
        action="store_true",
        help="leave glibc's malloc as it is "
        "(the mkdata command keeps freed memory: mkdata.runtime)",
    )
    args = parser.parse_args()
    if not args.default_allocator:
        keep_freed_memory()
    import bench_build
    import bench_decompose
    import bench_extract
    import bench_masks
    import bench_model
    import bench_unwrap

    benches = {
        "unwrap": bench_unwrap.run,
        "mask_quality": bench_masks.run,
        "decompose": bench_decompose.run,
        "build": bench_build.run,
        "extract": bench_extract.run,
        "model": bench_model.run,
        "train": bench_model.run_train,
    }
    args.out.mkdir(parents=True, exist_ok=True)
    for name, fn in benches.items():
        if args.only and name != args.only:
            continue
        result = {"benchmark": name, "command": " ".join(sys.argv), "machine": machine(args.device)}
        result.update(fn(repeats=args.repeats, device=args.device, timed=timed))
        path = args.out / f"{name}.json"
        path.write_text(json.dumps(result, indent=1))
        print(
            json.dumps(
                {k: v for k, v in result.items() if k not in ("machine", "per_image")}, indent=1
            )
        )
        print(f"-> {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
