"""mkdata build / catalog / report from the command line, and the report in a real browser."""

from __future__ import annotations

import json
import shutil
import subprocess

import numpy as np
import pytest
from PIL import Image
from typer.testing import CliRunner

from mkdata.cli import app

from .conftest import TINY, make_source

runner = CliRunner()


def flat(result) -> str:
    """The output with rich's line wrapping undone."""
    return " ".join(result.output.split())


def test_label_folders_the_folder_layout_does_not_read_are_named(tmp_path, portraits):
    """A tree with only images/non-makeup is no MT layout: its labels are unknown, and the build
    says which layout reads them; with that layout they are read."""
    folder = tmp_path / "src" / "images" / "non-makeup"
    folder.mkdir(parents=True)
    shutil.copy(portraits["grace_hopper"], folder / "hopper.jpg")
    args = ["build", str(tmp_path / "src"), "--pipeline", TINY, "--workers", "0"]
    result = runner.invoke(app, [*args, "-o", str(tmp_path / "a")])
    assert result.exit_code == 0, result.output
    text = flat(result)
    assert "layout folder, 1 sample (unknown 1)" in text
    assert "(images/non-makeup); --layout mt or --layout ladn take the labels" in text
    result = runner.invoke(app, [*args, "-o", str(tmp_path / "b"), "--layout", "mt"])
    assert result.exit_code == 0, result.output
    assert "1 sample (non-makeup 1)" in flat(result) and "labels unknown" not in flat(result)


def test_cli_build_catalog_and_errors(tmp_path, portraits):
    src = make_source(tmp_path / "src", portraits, extras=False)
    dataset = tmp_path / "ds"
    result = runner.invoke(
        app,
        [
            "build",
            str(src),
            "-o",
            str(dataset),
            "--pipeline",
            TINY,
            "--workers",
            "0",
            "--limit",
            "1",
        ],
    )
    assert result.exit_code == 0, result.output
    assert "1 ok, 0 failed, 3 skipped" in flat(result)
    assert "layout mt, 4 samples (makeup 2, non-makeup 2)" in flat(result)
    result = runner.invoke(
        app,
        [
            "catalog",
            str(dataset),
            "--where",
            "status == 'ok'",
            "--format",
            "json",
            "--columns",
            "id,status,recon_rmse",
        ],
    )
    assert result.exit_code == 0
    rows = json.loads(result.output)
    assert len(rows) == 1 and rows[0]["status"] == "ok" and rows[0]["recon_rmse"] > 0
    result = runner.invoke(
        app, ["catalog", str(dataset), "--format", "csv", "--columns", "id,label"]
    )
    assert result.output.splitlines()[0] == "id,label" and len(result.output.splitlines()) == 5
    result = runner.invoke(app, ["catalog", str(dataset), "--columns", "nope"])
    assert result.exit_code == 2 and "unknown columns" in flat(result)
    result = runner.invoke(app, ["catalog", str(tmp_path)])
    assert result.exit_code == 2 and "no catalog here" in flat(result)
    result = runner.invoke(app, ["build", str(tmp_path / "nothing"), "-o", str(tmp_path / "x")])
    assert result.exit_code == 2 and "source is not a folder" in flat(result)
    # --strict: exit 1 when a sample failed
    (src / "images" / "makeup" / "broken.png").write_bytes(b"garbage")
    result = runner.invoke(
        app,
        [
            "build",
            str(src),
            "-o",
            str(dataset),
            "--pipeline",
            TINY,
            "--workers",
            "0",
            "--limit",
            "1",
            "--strict",
        ],
    )
    assert result.exit_code == 1 and "broken.png" in flat(result)


def _chromium() -> str | None:
    return shutil.which("chromium") or shutil.which("chromium-browser")


def test_report_page_and_a_browser_screenshot(built, tmp_path):
    _, dataset, _ = built
    page = tmp_path / "report.html"
    result = runner.invoke(app, ["report", str(dataset), "-o", str(page), "--sort", "-recon_rmse"])
    assert result.exit_code == 0, result.output
    text = page.read_text()
    # thumbnails are files beside the page, lazily loaded; the samples come before the problems,
    # which are counted by kind with their rows folded away
    assert "data:image/png;base64," not in text
    files = sorted((tmp_path / "report_files").iterdir())
    assert len(files) == 4 * 9 and text.count("loading='lazy' src='report_files/") == 4 * 9
    assert all(f.name in text for f in files)
    assert (
        text.index("<h2>Samples") < text.index("<h2>Failures") < text.index("<h2>Source problems")
    )
    assert "broken.png" in text and "symlink_outside" in text and "<svg" in text
    assert text.count("<details>") == 2 and "<th>kind</th><th>count</th>" in text
    # a --sort the catalog cannot order by is one line before anything is written: the page
    # and its files stay as they were (before, an unknown column fell back to id unsaid, and a
    # list column such as sh ended in a traceback)
    for sort, why in (("nosuch", "is not a column"), ("-sh", "holds lists")):
        result = runner.invoke(app, ["report", str(dataset), "-o", str(page), "--sort", sort])
        lines = [line for line in result.output.splitlines() if line.strip()]
        assert result.exit_code == 2 and len(lines) == 1, (sort, result.output)
        assert lines[0].startswith(f"mkdata: error: {dataset}: --sort {sort}:") and why in lines[0]
        assert page.read_text() == text and sorted((tmp_path / "report_files").iterdir()) == files
    inline = tmp_path / "inline.html"
    result = runner.invoke(app, ["report", str(dataset), "-o", str(inline), "--inline"])
    assert result.exit_code == 0, result.output
    assert (
        inline.read_text().count("data:image/png;base64,") == 4 * 9
        and not (tmp_path / "inline_files").exists()
    )
    browser = _chromium()
    if browser is None:
        pytest.skip(
            "Chromium not installed (apt-get install chromium): the page itself was checked"
        )
    shot = tmp_path / "shot.png"
    subprocess.run(
        [
            browser,
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--disable-quic",
            "--no-first-run",
            "--disable-background-networking",
            "--disable-component-update",
            "--disable-sync",
            f"--user-data-dir={tmp_path / 'profile'}",
            "--window-size=1200,2400",
            f"--screenshot={shot}",
            page.as_uri(),
        ],
        capture_output=True,
        timeout=120,
        check=True,
    )
    pixels = np.asarray(Image.open(shot).convert("RGB")).astype(np.int32)
    # the page background is near-white; the thumbnails are faces over dark backdrops
    dark = (pixels.sum(axis=2) < 200).mean()
    colours = len(np.unique(pixels[::4, ::4].reshape(-1, 3) // 8, axis=0))
    assert dark > 0.02, "no thumbnails rendered"
    assert colours > 500, "the screenshot has too few colours to show photos"


def test_catalog_table_keeps_the_source_path_and_says_shared_values_once():
    import io

    import pandas as pd
    from rich.console import Console

    from mkdata.cli.dataset import catalog_table

    frame = pd.DataFrame(
        {
            "id": ["a" * 16, "b" * 16],
            "source_path": ["images/unknown/AFLW2000_image00202.jpg", "images/unknown/exp_8.jpg"],
            "label": ["unknown", "unknown"],
            "split": ["all", "all"],
            "status": ["ok", "ok"],
            "recon_rmse": [0.0199, 0.024],
            "recon_ssim": [0.9556, 0.9473],
            "mean_makeup": [0.0057, float("nan")],
            "error": [None, None],
            "exr_path": ["samples/" + "a" * 16 + "/d109dc3cf1-18f372858b966303/materials.exr"] * 2,
        }
    )
    default = list(frame.columns)[:-1]
    for width in (80, 200):
        buffer = io.StringIO()
        table = catalog_table(frame, None, default, "t", width=width)
        Console(file=buffer, width=width).print(table)
        text = buffer.getvalue()
        assert "every row: label unknown, split all, status ok" in " ".join(text.split())
        assert "a" * 16 in text  # whole: the sample's folder name
        assert "error" not in text  # no row has one
        # the paths are there whole, folded at 80 columns rather than cut
        cells = "".join(
            line.split("│")[2].strip() for line in text.splitlines() if line.count("│") > 3
        )
        assert "images/unknown/AFLW2000_image00202.jpg" in cells
    # columns asked for: all shown, the two long ones share what the short ones leave
    buffer = io.StringIO()
    asked = ["id", "source_path", "label", "exr_path"]
    Console(file=buffer, width=80).print(catalog_table(frame, asked, default, "t", width=80))
    rows = [line for line in buffer.getvalue().splitlines() if line.count("│") == 5]
    assert rows[0].split("│")[3].strip() == "unknown"
    assert all(len(line) <= 80 for line in buffer.getvalue().splitlines())
    buffer = io.StringIO()
    table = catalog_table(frame, ["id", "split"], default, "t", width=200)
    Console(file=buffer, width=200).print(table)
    assert "a" * 16 in buffer.getvalue() and "every row" not in buffer.getvalue()
