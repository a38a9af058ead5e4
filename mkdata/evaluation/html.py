"""The HTML page of an evaluation report: the summary table and the worst and best cases."""

from __future__ import annotations

import base64
import html
import json
from pathlib import Path


def _img(path: Path) -> str:
    if not path.is_file():
        return ""
    data = base64.b64encode(path.read_bytes()).decode("ascii")
    return f"<img src='data:image/png;base64,{data}' style='max-width:100%'>"


def write_eval_html(
    report: dict, path: str | Path, *, root: Path | None = None, cases: int = 3
) -> Path:
    """``report`` as a page; cases carry ``sheet`` (a PNG path) or ``thumbnails`` (paths under
    ``root``)."""
    path = Path(path)
    key = report.get("rank_by")
    parts = [
        "<!doctype html><html><head><meta charset='utf-8'><title>mkdata eval "
        f"{html.escape(report['kind'])}</title>",
        "<style>body{font-family:system-ui,sans-serif;margin:24px}table{border-collapse:collapse}"
        "td,th{border:1px solid #ccc;padding:3px 8px}.thumbs "
        "img{width:128px;margin:2px}</style></head><body>",
        f"<h1>mkdata eval {html.escape(report['kind'])}</h1>",
        "<pre>"
        + html.escape(
            json.dumps(
                {k: v for k, v in report.items() if k not in ("cases", "summary", "by_label")},
                indent=1,
                default=str,
            )
        )
        + "</pre>",
        "<h2>Summary</h2><table><tr><th>metric</th><th>median</th><th>p90</th><th>max</th><th>n</th></tr>",
    ]
    for name, s in report.get("summary", {}).items():
        parts.append(
            f"<tr><td>{html.escape(name)}</td><td>{s['median']:.4f}</td><td>{s['p90']:.4f}</td><td>{s['max']:.4f}</td><td>{s['n']}</td></tr>"
        )
    parts.append("</table>")
    rows = [c for c in report.get("cases", []) if key and c.get(key) is not None]
    rows.sort(key=lambda c: c[key])
    for title, chosen in (("Worst", rows[::-1][:cases]), ("Best", rows[:cases])):
        parts.append(f"<h2>{title} {cases} by {html.escape(str(key))}</h2>")
        for c in chosen:
            parts.append(
                f"<h3>{html.escape(str(c.get('case') or c.get('source_path')))}: {key} = "
                f"{c[key]:.4f}</h3>"
            )
            if c.get("sheet"):
                parts.append(_img(Path(c["sheet"])))
            elif c.get("thumbnails") and root is not None:
                parts.append(
                    "<div class='thumbs'>"
                    + "".join(_img(root / t) for t in c["thumbnails"])
                    + "</div>"
                )
    parts.append("</body></html>")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(parts))
    return path
