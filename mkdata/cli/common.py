"""What every command group shares: the typer apps, the options used by several commands, the
one-line error, and the checks made before any work."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Optional

import typer
from rich.console import Console
from rich.markup import escape

from mkdata.errors import MkdataError
from mkdata.resources import preset_names

EXTRACTOR_HELP = (
    "'prior' (the default, no checkpoint), 'prior:BARE.npz' (the default with a bare-skin model of "
    "mkdata model fit --kind albedo --where \"label == 'non-makeup'\"), 'prior:DATASET' (the "
    "bare-skin "
    "subspace mkdata build fitted on a dataset's non-makeup faces), 'prior:NATURAL.json' (the "
    "default with the natural "
    "colours of mkdata train prior), a checkpoint of mkdata train coverage (the learned coverage "
    "of lipstick, eyeshadow and blush) or one of mkdata train extractor"
)
BUILD_EXTRACTOR_HELP = (
    "'prior:dataset' (the default: the prior extractor with bare-skin subspaces fitted on the "
    "dataset's own "
    "non-makeup faces, each of those held out of the subspace it gets; the plain prior below "
    "--bare-min-faces), or any --extractor of mkdata extract; a changed extractor only re-extracts"
)
app = typer.Typer(
    name="mkdata",
    help="UV-space makeup datasets and makeup models from portrait collections (Yang et al., EG "
    "2023).",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
layout_app = typer.Typer(help="Inspect and export the UV layout.", no_args_is_help=True)
app.add_typer(layout_app, name="layout")
train_app = typer.Typer(help="Train the learned parts.", no_args_is_help=True)
app.add_typer(train_app, name="train")
model_app = typer.Typer(
    help="PCA makeup models of a dataset (paper Sec. 6.1).", no_args_is_help=True
)
app.add_typer(model_app, name="model")
eval_app = typer.Typer(
    help="Evaluations: synthetic ground truth, Table 1 on real portraits, relighting, false "
    "makeup, "
    "removal of makeup painted on bare portraits.",
    no_args_is_help=True,
)
app.add_typer(eval_app, name="eval")

# Options shared by the per-image commands (typer allows one Option object in several commands).
THREADS = typer.Option(
    None,
    "--threads",
    help="compute threads (default: the cores this process may use; mkdata build divides them "
    "among its --workers)",
)
OUTPUT = typer.Option(..., "-o", "--output", help="output folder")
MASK = typer.Option(None, "--mask", help="segmentation label map of the image")
LABELS = typer.Option(
    "celebamask19", "--labels", help="label order of --mask (celebamask19, mt14, or a TOML file)"
)
UV_SIZE = typer.Option(None, "--uv-size", help="texture size (128, 256, 512, 1024)")
UV_LAYOUT = typer.Option(
    None, "--uv-layout", help="mp468-v1 (default) or an OBJ with the MediaPipe topology"
)

PRESET_HELP = f"preset name ({', '.join(preset_names())}) or TOML file"
PIPELINE = typer.Option("eg2023", "--pipeline", help=PRESET_HELP)
MAX_PIXELS = typer.Option(50_000_000, "--max-pixels", help="refuse larger images")
DEVICE = typer.Option("cpu", "--device", help="cpu, cuda, cuda:N or auto")
IMAGE = typer.Argument(..., help="portrait image file")
FACE_MODEL = typer.Option(
    "mediapipe", "--face-model", help="mediapipe (default) or flame (needs --flame-dir)"
)
COMPOSITE = typer.Option(
    "auto",
    "--composite",
    help="how the edit goes into the photo: auto (a makeup change added to the photo, a change "
    "of light multiplied into it; pixels the edit does not change keep their values), delta "
    "(every change added), ratio (every change multiplied) or render (the full re-render pasted "
    "over the face)",
)
FLAME_DIR = typer.Option(
    None,
    "--flame-dir",
    help="folder of the FLAME 2020 files (generic_model.pkl, FLAME_texture.npz, ...)",
)


def face_setup(
    pipeline,
    *,
    uv_size=None,
    uv_layout=None,
    face_model: str = "mediapipe",
    flame_dir: Optional[Path] = None,
):
    """The :class:`~mkdata.face_setup.FaceSetup` of a command's options (resolved once, before any
    portrait is read)."""
    from mkdata.face_setup import resolve_face_setup

    return resolve_face_setup(
        pipeline, uv_size=uv_size, uv_layout=uv_layout, face_model=face_model, flame_dir=flame_dir
    )


def register_flame_from_environment() -> None:
    """``MKDATA_FLAME_DIR``: the user's FLAME folder for commands that read results in FLAME's UV
    space (``edit``, ``export``, ``model fit``, ...): its layout is registered, loaded on first
    use."""
    import os

    folder = os.environ.get("MKDATA_FLAME_DIR")
    if folder:
        from mkdata.geometry.flame.backend import register_flame_layout

        register_flame_layout(folder, load=False)


console = Console(stderr=True)
out = Console()


def check_composite(mode: str) -> None:
    from mkdata.render.composite import COMPOSITE_MODES

    if mode not in COMPOSITE_MODES:
        raise MkdataError(f"--composite must be one of {', '.join(COMPOSITE_MODES)}, got {mode!r}")


def plain(value) -> str:
    """``value`` as text that rich prints as it is in a styled line: a name such as
    ``[red]look.jpg`` keeps its brackets instead of being read as a style."""
    return escape(str(value))


#: what was said when Ctrl-C ended the command (empty: nothing yet; :func:`say_interrupted`)
INTERRUPTED: list[str] = []


def say_interrupted(detail: str = "") -> None:
    """Say once that Ctrl-C ended the command, with ``detail`` (what was kept, how to go on)."""
    if INTERRUPTED:
        return
    INTERRUPTED.append(detail)
    console.print("[red]interrupted[/]" + (f": {plain(detail)}" if detail else ""))


def faces_note(faces_found: int) -> str:
    """What a summary line says of the other faces of a photo ("" for one face)."""
    if faces_found <= 1:
        return ""
    return f"; {faces_found} faces found, the largest taken"


def fail(error: MkdataError) -> None:
    console.print(f"[bold red]mkdata: error:[/] {plain(error)}", highlight=False, soft_wrap=True)
    raise typer.Exit(2)


def resolve_device(device: str) -> str:
    import torch

    if device == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    if device.startswith("cuda") and not torch.cuda.is_available():
        raise MkdataError(f"--device {device}: CUDA is not available on this machine")
    if device != "cpu" and not device.startswith("cuda"):
        raise MkdataError(f"--device must be cpu, cuda, cuda:N or auto, got {device!r}")
    return device


def _write_report(report: dict, output: Path, root: Optional[Path] = None) -> None:
    from mkdata.evaluation.html import write_eval_html

    output.parent.mkdir(parents=True, exist_ok=True)
    tmp = output.with_name(f".{output.name}.tmp")
    tmp.write_text(json.dumps(report, indent=1, default=str))
    tmp.replace(output)
    page = write_eval_html(report, output.with_suffix(".html"), root=root)
    out.print(f"[green]{plain(output)}[/] and {plain(page)}")
    for name, s in report.get("summary", {}).items():
        out.print(
            f"  {name:28s} median {s['median']:.4f}  p90 {s['p90']:.4f}  max {s['max']:.4f}  "
            f"(n={s['n']})"
        )


def _progress_bar(label: str):
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    return Progress(
        TextColumn(label),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("{task.fields[last]}", markup=False),
        TimeElapsedColumn(),
        console=console,
    )


def geometry_sources(bases: Optional[Path]):
    """Portraits whose geometries the synthetic evaluations use: the public-domain ones, then
    those of ``--bases FOLDER`` (6 in all)."""
    from mkdata.evaluation.synthetic import default_geometry_sources

    if bases is not None and not bases.is_dir():
        raise MkdataError("--bases is not a folder", bases)
    return default_geometry_sources(bases)


@app.callback()
def _root() -> None:
    """UV-space makeup datasets and makeup models from portrait collections (Yang et al., EG
    2023)."""
    register_flame_from_environment()


def check_dataset_output(location: str) -> None:
    """The checks before a build: a folder as :func:`mkdata.io.files.check_output_folder`; an
    object-store URL must be reachable (bucket, credentials), in one line."""
    from mkdata.dataset.store import is_url, open_store
    from mkdata.io.files import check_output_folder

    if not is_url(location):
        check_output_folder(location)
        return
    store = open_store(location)
    try:
        store.fs.ls(store.root.split("/", 1)[0])
    except FileNotFoundError:
        raise MkdataError("no such bucket", location) from None
    except Exception as exc:  # noqa: BLE001 - whatever the client raises, in one line
        raise MkdataError(
            f"cannot reach the store ({type(exc).__name__}: {exc})", location
        ) from None
