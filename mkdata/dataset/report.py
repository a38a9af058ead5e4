"""``mkdata report``: the HTML page of a dataset: a summary and histograms (inline SVG), then the
samples with their thumbnails, then failures and source problems summarised by kind (the rows
behind ``<details>``). Thumbnails are copied into a folder beside the page (``REPORT_files/``)
and load lazily, so a page of hundreds of samples opens at once; ``inline`` writes one
self-contained file with the thumbnails as data URIs instead (to attach to a message)."""

from __future__ import annotations

import base64
import html
import math
import shutil
from collections import Counter
from pathlib import Path

import numpy as np

from mkdata.dataset.build import THUMBNAILS
from mkdata.dataset.catalog import catalog_schema_spec, parse_manifest, read_catalog
from mkdata.dataset.store import is_url, read_dataset_file
from mkdata.errors import ConfigError, check_number

HISTOGRAMS = (
    ("recon_rmse", "Table 1 RMSE (sRGB, skin)"),
    ("recon_ssim", "Table 1 SSIM (skin)"),
    ("mean_makeup", "mean 1 - A over skin"),
    ("makeup_coverage", "makeup coverage (1 - A > 0.1)"),
    ("observed_skin_fraction", "observed UV skin"),
    ("seconds_total", "seconds per sample"),
)

_STYLE = """
body{font-family:system-ui,sans-serif;margin:24px;background:#fafafa;color:#222}
h1{margin:0 0 4px}h2{margin-top:28px;border-bottom:1px solid #ccc}
.meta{color:#555;font-size:14px}.hists{display:flex;flex-wrap:wrap;gap:16px}
.hist{background:#fff;border:1px solid #ddd;padding:8px}.hist div{font-size:13px}
table{border-collapse:collapse;font-size:13px}td,th{border:1px solid #ddd;padding:3px 8px;
text-align:left}
.sample{background:#fff;border:1px solid #ddd;margin:8px 0;padding:6px}
.sample .cap{font-size:13px;margin-bottom:4px}.thumbs{display:flex;gap:4px;flex-wrap:wrap}
.thumbs figure{margin:0;text-align:center;font-size:11px;color:#555}
.thumbs img{width:112px;height:112px;object-fit:contain;background:#333;display:block}
.failed{color:#b00}summary{cursor:pointer;margin:4px 0}
"""


def _kinds_table(counts: Counter, title: str) -> str:
    rows = "".join(
        f"<tr><td>{html.escape(str(kind))}</td><td>{n}</td></tr>"
        for kind, n in counts.most_common()
    )
    return f"<table><tr><th>{html.escape(title)}</th><th>count</th></tr>{rows}</table>"


def _failure_kind(reason) -> str:
    """The kind of a failure reason: its text up to the first parenthesis or colon."""
    text = str(reason or "unknown")
    for mark in (" (", ": "):
        text = text.split(mark)[0]
    return text[:80]


def _data_uri(data: bytes | None) -> str:
    if not data:
        return ""
    return "data:image/png;base64," + base64.b64encode(data).decode("ascii")


def histogram_svg(
    values: np.ndarray, title: str, bins: int = 20, width: int = 260, height: int = 120
) -> str:
    """An inline SVG histogram of finite ``values`` with its median marked."""
    values = np.asarray(values, dtype=np.float64)
    values = values[np.isfinite(values)]
    if values.size == 0:
        return f'<div class="hist"><div>{html.escape(title)}: no values</div></div>'
    lo, hi = float(values.min()), float(values.max())
    if hi - lo < 1e-12:
        lo, hi = lo - 0.5 * max(abs(lo), 1e-3), hi + 0.5 * max(abs(hi), 1e-3)
    counts, edges = np.histogram(values, bins=bins, range=(lo, hi))
    top = max(1, int(counts.max()))
    bar_w = width / bins
    bars = "".join(
        f'<rect x="{i * bar_w:.1f}" y="{height - 20 - (c / top) * (height - 30):.1f}" '
        f'width="{bar_w - 1:.1f}" '
        f'height="{(c / top) * (height - 30):.1f}" '
        f'fill="#4a78b5"><title>{edges[i]:.4g}-{edges[i + 1]:.4g}: {c}</title></rect>'
        for i, c in enumerate(counts)
    )
    median = float(np.median(values))
    mx = (median - lo) / (hi - lo) * width
    return (
        f'<div class="hist"><div>{html.escape(title)} (n={values.size}, median {median:.4g})</div>'
        f'<svg width="{width}" height="{height}" xmlns="http://www.w3.org/2000/svg">{bars}'
        f'<line x1="{mx:.1f}" x2="{mx:.1f}" y1="0" y2="{height - 20}" stroke="#d33" '
        'stroke-width="2"/>'
        f'<text x="0" y="{height - 5}" font-size="11">{lo:.4g}</text>'
        f'<text x="{width}" y="{height - 5}" font-size="11" '
        f'text-anchor="end">{hi:.4g}</text></svg></div>'
    )


def _fmt(value, digits: int = 4) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "-"
    return f"{value:.{digits}f}" if isinstance(value, float) else html.escape(str(value))


def _sort_key(sort: str, frame, dataset) -> tuple[bool, str]:
    """``--sort`` as (descending, column): a column of the catalog that holds one value per row
    (not a list such as ``sh`` or ``face_box``), else a one-line error naming the dataset."""
    descending = sort.startswith("-")
    key = sort[1:] if descending else sort
    lists = {c["name"] for c in catalog_schema_spec()["columns"] if c["type"].startswith("list")}
    sortable = [c for c in frame.columns if c not in lists]
    if key not in sortable:
        why = "holds lists, which have no order" if key in frame.columns else "is not a column"
        raise ConfigError(f"--sort {sort}: {key!r} {why}; sortable: {', '.join(sortable)}", dataset)
    return descending, key


def write_report(
    dataset: str | Path,
    output: str | Path,
    *,
    where: str | None = None,
    max_samples: int = 200,
    sort: str = "id",
    inline: bool = False,
) -> Path:
    """Write the report page of ``dataset`` to ``output``; returns its path.

    ``sort``: a catalog column of one value per row (prefix ``-`` for descending), e.g.
    ``-recon_rmse`` to see the worst reconstructions first; any other is a ConfigError, raised
    before anything is written. At most ``max_samples`` samples get thumbnails. ``inline``: one
    self-contained file (thumbnails as data URIs) instead of the page plus ``OUTPUT_files/``.
    """
    check_number("--max-samples", max_samples, at_least=0)
    remote = is_url(dataset)
    dataset = str(dataset).rstrip("/") if remote else Path(dataset)
    name = dataset.rsplit("/", 1)[-1] if remote else dataset.name
    output = Path(output)
    frame = read_catalog(dataset, where)
    descending, key = _sort_key(sort, frame, dataset)  # before the page's old files go
    manifest_bytes = read_dataset_file(dataset, "dataset.json")
    manifest = parse_manifest(manifest_bytes, f"{dataset}/dataset.json") if manifest_bytes else {}
    ok = frame[frame["status"] == "ok"]
    failed = frame[frame["status"] == "failed"]
    files = output.with_name(f"{output.stem}_files")
    if not inline:
        shutil.rmtree(files, ignore_errors=True)
        files.mkdir(parents=True, exist_ok=True)

    def source(rel: str, copy: str) -> str:
        """The img src of a thumbnail: a data URI, or a copy beside the page."""
        data = read_dataset_file(dataset, rel)
        if inline or not data:
            return _data_uri(data)
        (files / copy).write_bytes(data)
        return f"{files.name}/{copy}"

    parts = [
        "<!doctype html><html><head><meta charset='utf-8'><title>mkdata report: "
        f"{html.escape(name)}</title>",
        f"<style>{_STYLE}</style></head><body>",
        f"<h1>mkdata dataset {html.escape(name)}</h1>",
        "<div class='meta'>"
        f"source {html.escape(str(manifest.get('source', '?')))} &middot; layout "
        f"{html.escape(str(manifest.get('recipe', {}).get('name', '?')))}"
        f" &middot; pipeline {html.escape(str(manifest.get('pipeline', '?')))} (config "
        f"{html.escape(str(manifest.get('config_hash', '?')))})"
        f" &middot; UV {html.escape(str(manifest.get('uv_layout', '?')))} "
        f"{manifest.get('uv_size', '?')}px &middot; mkdata "
        f"{html.escape(str(manifest.get('mkdata_version', '?')))}"
        f" &middot; updated {html.escape(str(manifest.get('updated', '?')))}<br>"
        f"{len(frame)} samples{' matching ' + html.escape(where) if where else ''}: {len(ok)} ok, "
        f"{len(failed)} failed, "
        f"{int((frame['status'] == 'skipped').sum())} skipped</div>",
    ]
    parts.append("<h2>Quality</h2><div class='hists'>")
    for column, title in HISTOGRAMS:
        parts.append(histogram_svg(ok[column].to_numpy(dtype=np.float64), title))
    parts.append("</div>")
    if len(ok):
        by_label = ok.groupby("label")[["recon_rmse", "recon_ssim", "mean_makeup"]].median()
        parts.append(
            "<h3>Medians by label</h3><table><tr><th>label</th><th>RMSE</th><th>SSIM</th><th>mean "
            "1-A</th></tr>"
        )
        for label, r in by_label.iterrows():
            parts.append(
                f"<tr><td>{html.escape(str(label))}</td><td>{_fmt(r['recon_rmse'])}</td><td>{_fmt(r['recon_ssim'])}</td><td>{_fmt(r['mean_makeup'])}</td></tr>"
            )
        parts.append("</table>")
    shown = ok.sort_values(key, ascending=not descending, na_position="last").head(max_samples)
    parts.append(f"<h2>Samples ({len(shown)} of {len(ok)} ok, by {html.escape(sort)})</h2>")
    for _, r in shown.iterrows():
        thumbs = list(r["thumbnails"]) if r["thumbnails"] is not None else []
        figures = "".join(
            f"<figure><img alt='{name}' loading='lazy' "
            f"src='{source(path, f'{r.id}_{name}.png')}'>"
            f"<figcaption>{name}</figcaption></figure>"
            for name, path in zip(THUMBNAILS, thumbs)
        )
        parts.append(
            f"<div class='sample'><div class='cap'><b>{r['id']}</b> "
            f"{html.escape(r['source_path'])} &middot; "
            f"{html.escape(r['label'])}/{html.escape(r['split'])}"
            f" &middot; RMSE {_fmt(r['recon_rmse'])} SSIM {_fmt(r['recon_ssim'])} &middot; mean "
            f"1-A {_fmt(r['mean_makeup'])}"
            f" &middot; yaw {_fmt(r['pose_yaw_deg'], 1)}&deg;</div><div "
            f"class='thumbs'>{figures}</div></div>"
        )
    parts.append(f"<h2>Failures ({len(failed)})</h2>")
    if len(failed):
        parts.append(_kinds_table(Counter(_failure_kind(e) for e in failed["error"]), "reason"))
        parts.append(
            f"<details><summary>the {len(failed)} failed samples</summary>"
            "<table><tr><th>id</th><th>source</th><th>reason</th></tr>"
        )
        for _, r in failed.iterrows():
            parts.append(
                f"<tr class='failed'><td>{r['id']}</td><td>{html.escape(r['source_path'])}</td>"
                f"<td>{html.escape(str(r['error']))}</td></tr>"
            )
        parts.append("</table></details>")
    problems = manifest.get("problems", [])
    parts.append(f"<h2>Source problems ({len(problems)})</h2>")
    if problems:
        parts.append(_kinds_table(Counter(p["kind"] for p in problems), "kind"))
        parts.append(
            f"<details><summary>the {len(problems)} "
            f"problems{' (first 500)' if len(problems) > 500 else ''}</summary>"
            "<table><tr><th>kind</th><th>path</th><th>reason</th></tr>"
        )
        for p in problems[:500]:
            parts.append(
                f"<tr><td>{html.escape(p['kind'])}</td><td>{html.escape(p['path'])}</td><td>{html.escape(p['reason'])}</td></tr>"
            )
        parts.append("</table></details>")
    parts.append("</body></html>")
    output.parent.mkdir(parents=True, exist_ok=True)
    tmp = output.with_name(f".{output.name}.tmp")
    tmp.write_text("\n".join(parts))
    tmp.replace(output)
    return output
