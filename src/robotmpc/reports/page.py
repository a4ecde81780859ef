"""Parts shared by robotmpc's self-contained HTML pages: the style, the page's own checks
(read by the browser tests), numbers as text, and figures embedded as data URIs."""

from __future__ import annotations

import base64
import html
import math
from collections.abc import Iterable
from pathlib import Path
from typing import Any

__all__ = ["SCRIPT", "STYLE", "embedded", "figures_html", "number"]

STYLE = """
body { font-family: system-ui, -apple-system, "Segoe UI", sans-serif; margin: 0 auto; max-width: 1100px;
       padding: 1.5rem; color: #1d1d1f; line-height: 1.45; }
h1 { margin-bottom: 0.2rem; } h2 { border-bottom: 2px solid #ddd; padding-bottom: 0.2rem; margin-top: 2.2rem; }
.subtitle { color: #555; margin-top: 0; }
.cards { display: flex; flex-wrap: wrap; gap: 0.8rem; margin: 1rem 0; }
.card { border: 1px solid #ddd; border-radius: 8px; padding: 0.6rem 0.9rem; min-width: 11rem; background: #fafafa; }
.card .value { font-size: 1.35rem; font-weight: 600; } .card .label { color: #555; font-size: 0.85rem; }
table { border-collapse: collapse; width: 100%; font-size: 0.85rem; margin: 0.8rem 0; }
th, td { border-bottom: 1px solid #e4e4e4; padding: 0.25rem 0.45rem; text-align: left; vertical-align: top; }
th { background: #f2f2f2; position: sticky; top: 0; } td.num { text-align: right; font-variant-numeric: tabular-nums; }
td.better { color: #0a7a2f; } td.worse { color: #b3261e; }
figure { margin: 1rem 0; } figure img { max-width: 100%; border: 1px solid #eee; }
figcaption { color: #444; font-size: 0.9rem; }
.animations { display: flex; flex-wrap: wrap; gap: 1rem; } .animations figure { flex: 1 1 300px; }
.note { background: #f6f8fa; border-left: 4px solid #8ab; padding: 0.5rem 0.8rem; margin: 0.6rem 0; }
code { background: #f2f2f2; padding: 0 0.2rem; border-radius: 3px; }
"""

# Checks run by the page itself; a browser test reads their verdict from the body's attributes.
SCRIPT = """
window.robotmpcErrors = [];
window.addEventListener('error', function (e) { window.robotmpcErrors.push(String(e.message || e)); });
(function () {
  var original = console.error;
  console.error = function () { window.robotmpcErrors.push(Array.prototype.join.call(arguments, ' ')); original.apply(console, arguments); };
})();
window.addEventListener('load', function () {
  var images = Array.prototype.slice.call(document.images);
  var broken = images.filter(function (img) { return !(img.complete && img.naturalWidth > 0); });
  document.body.setAttribute('data-images', String(images.length));
  document.body.setAttribute('data-broken-images', String(broken.length));
  document.body.setAttribute('data-errors', String(window.robotmpcErrors.length));
  document.body.setAttribute('data-checked', 'yes');
});
"""


def number(value: Any) -> str:
    """A number for a table cell: 5 significant digits in [1e-3, 1e5), else scientific;
    ``-`` for None; anything else as escaped text."""
    if value is None:
        return "-"
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        if value == 0 or (math.isfinite(value) and 1e-3 <= abs(value) < 1e5):
            return f"{value:.5g}"
        return f"{value:.4e}"
    return html.escape(str(value))


def embedded(path: Path, mime: str) -> str:
    """The file as a ``data:`` URI."""
    return f"data:{mime};base64," + base64.b64encode(path.read_bytes()).decode("ascii")


def figures_html(folder: Path, entries: Iterable[tuple[str, str]], mime: str = "image/png") -> str:
    """``<figure>`` elements of the files ``(name, caption)`` in ``folder`` that exist."""
    parts = []
    for name, caption in entries:
        path = folder / name
        if path.exists():
            parts.append(
                f"<figure><img src='{embedded(path, mime)}' alt='{html.escape(caption)}'>"
                f"<figcaption>{html.escape(caption)}</figcaption></figure>"
            )
    return "\n".join(parts)
