"""``make demo``: run mkdata on the public-domain portraits our dependencies ship.

The portraits are matplotlib's ``grace_hopper.jpg`` and scikit-image's ``astronaut.png`` (both
public domain). Results go to ``--out`` (default ``demo-output/``), one folder per portrait.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

from rich.console import Console


def demo_portraits() -> dict[str, Path]:
    import matplotlib.cbook
    import skimage.data

    return {
        "grace_hopper": Path(matplotlib.cbook.get_sample_data("grace_hopper.jpg", asfileobj=False)),
        "astronaut": Path(os.path.dirname(skimage.data.__file__)) / "astronaut.png",
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("demo-output"))
    parser.add_argument("--pipeline", default="eg2023", help="preset of the unwrap")
    parser.add_argument("--decompose-pipeline", default="preview", help="preset of the decomposition")
    args = parser.parse_args(argv)
    console = Console()

    from mkdata.config import load_pipeline
    from mkdata.steps.unwrap import unwrap_portrait, write_unwrap
    from mkdata.uv.layout import load_layout

    from mkdata.steps.decompose import decompose, write_decomposition

    config = load_pipeline(args.pipeline)
    fast = load_pipeline(args.decompose_pipeline)
    layout = load_layout()
    for name, path in demo_portraits().items():
        with console.status(f"unwrapping {name}"):
            result = unwrap_portrait(path, config=config, layout=layout)
            paths = write_unwrap(result, args.out / name / "unwrap")
        with console.status(f"decomposing {name} ({fast.name})"):
            unwrapped = unwrap_portrait(path, config=fast, layout=layout)
            decomposition = decompose(unwrapped, fast)
            paths.update({f"decompose/{k}": v for k, v in write_decomposition(decomposition, args.out / name / "decompose", config=fast).items()})
        console.print(f"[green]{name}[/]: {path}")
        for key, file in paths.items():
            console.print(f"  {key:24s} {file}")
    console.print(f"\nResults are in [bold]{args.out.resolve()}[/]: open */unwrap/sheet.png and */decompose/sheet.png.")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
