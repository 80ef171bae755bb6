"""A static HTML page of a report's plots (``make demo``: ``out/demo/index.html``), drawn
by the console's vendored plotting library from the data of the very figures saved as
PNGs (:mod:`tuner.report.figures`). One self-contained file: the library, its style and
the data are inlined, so the page opens from disk with no server and no network.

Pure apart from reading the vendored files: :func:`html_page` returns the text.
"""
from __future__ import annotations

import html
import json
from pathlib import Path
from typing import Any, Sequence

VENDOR = Path(__file__).with_name("static") / "vendor"

_CSS = """
body { margin:0; background:#14171c; color:#d7dce3; font:13px/1.4 "DejaVu Sans",
       system-ui, sans-serif; }
header { padding:8px 16px; background:#0f1115; border-bottom:1px solid #2b313b; }
header b { color:#4aa3ff; letter-spacing:.04em; }
main { padding:12px 16px; }
section { background:#1c2027; border:1px solid #2b313b; border-radius:4px;
          padding:10px 12px; margin-bottom:12px; }
h2 { margin:0 0 6px; font-size:14px; }
h2 a { color:#8a93a0; font-weight:400; font-size:12px; margin-left:8px; }
.axes { display:inline-block; vertical-align:top; width:49%; min-width:420px; }
.u-legend { font-size:11px; color:#d7dce3; }
.uplot { color:#d7dce3; }
.legend { font-size:11px; color:#d7dce3; margin:2px 0 8px 40px; }
.legend span { margin-right:14px; white-space:nowrap; }
.legend i { display:inline-block; width:18px; margin-right:5px; vertical-align:middle; }
"""



def html_page(figures: Sequence[dict[str, Any]], title: str) -> str:
    """The page: the vendored uPlot and its style inlined, the figures' data as JSON."""
    js = (VENDOR / "uPlot.iife.min.js").read_text()
    page_js = (VENDOR.parent / "report.js").read_text()
    css = (VENDOR / "uPlot.min.css").read_text()
    data = json.dumps(list(figures), allow_nan=False, separators=(",", ":"))
    data = data.replace("</", "<\\/")                # never ends the script element
    return ("<!doctype html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
            f"<title>{html.escape(title)}</title>"
            f"<style>{css}</style><style>{_CSS}</style></head><body>"
            f"<header><b>servotwin</b> {html.escape(title)} — the report's plots, drawn "
            "from the same data as the PNGs (uPlot 1.6.32, inlined)</header>"
            "<main id=\"main\"></main>"
            f"<script>{js}</script><script>const FIGURES = {data};</script>"
            f"<script>{page_js}</script></body></html>\n")


def write_html(path: Path, figures: Sequence[dict[str, Any]], title: str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(html_page(figures, title))
    return path
