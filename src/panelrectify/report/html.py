"""HTML building blocks of the report: escaped text, numbers with their keys, tables, inline figures.

The page is one self-contained file: CSS inline, figures as ``data:image/png;base64`` URIs, no
script, font or style sheet from anywhere else, so it opens from disk with no network.
"""

from __future__ import annotations

import base64
import html
import math
import struct
from collections.abc import Iterable, Sequence

__all__ = ["esc", "fmt", "num", "table", "kv_table", "figure", "section", "page", "png_size",
           "note", "thumbs"]

_CSS = """
:root { color-scheme: light; }
body { font-family: system-ui, -apple-system, "Segoe UI", Roboto, "DejaVu Sans", sans-serif;
       margin: 0; background: #f4f5f7; color: #1d2330; font-size: 15px; line-height: 1.45; }
main { max-width: 1160px; margin: 0 auto; padding: 8px 24px 40px; }
header { background: #1d2d44; color: #fff; padding: 16px 24px 12px; }
header h1 { margin: 0 auto; max-width: 1160px; font-size: 24px; font-weight: 600; }
header p { margin: 4px auto 0; max-width: 1160px; color: #c9d3e3; font-size: 14px; }
nav { max-width: 1160px; margin: 10px auto 0; font-size: 13px; }
nav a { color: #9fd0ff; margin-right: 14px; text-decoration: none; }
section { background: #fff; border-radius: 6px; padding: 6px 20px 14px; margin: 16px 0;
          box-shadow: 0 1px 2px rgba(0,0,0,.08); }
h2 { font-size: 19px; margin: 12px 0 8px; border-bottom: 1px solid #e3e6ea; padding-bottom: 4px; }
h3 { font-size: 15px; margin: 14px 0 6px; }
table { border-collapse: collapse; margin: 6px 0 10px; font-size: 14px; }
th, td { padding: 3px 10px; border-bottom: 1px solid #eceef1; text-align: left; vertical-align: top; }
th { background: #f0f2f5; font-weight: 600; }
td.n, th.n { text-align: right; font-variant-numeric: tabular-nums; }
.grid2 { display: flex; flex-wrap: wrap; gap: 8px 36px; }
.grid2 > div { flex: 1 1 420px; }
figure { margin: 10px 0 16px; }
figure img { max-width: 100%; height: auto; display: block; border: 1px solid #e3e6ea; }
.thumbs { display: flex; flex-wrap: wrap; gap: 10px 14px; }
figure.thumb { width: 178px; margin: 0; }
figure.thumb figcaption { font-size: 12px; }
figcaption { font-size: 13px; color: #4a5263; margin-top: 4px; max-width: 1100px; }
.note { font-size: 13px; color: #4a5263; background: #f7f4e8; border-left: 3px solid #d9b84a;
        padding: 4px 10px; margin: 8px 0; }
.scroll { max-height: 420px; overflow-y: auto; border: 1px solid #eceef1; display: inline-block; }
footer { font-size: 12px; color: #6a7282; margin-top: 18px; }
"""


def esc(text: object) -> str:
    """HTML-escaped ``str(text)`` (quotes too, so it is safe in attributes)."""
    return html.escape(str(text), quote=True)


def fmt(value: object, digits: int = 4) -> str:
    """A number for people: ``digits`` significant digits, ``n/a`` for None or NaN."""
    if value is None:
        return "n/a"
    if isinstance(value, (bool,)):
        return "yes" if value else "no"
    if isinstance(value, int):
        return f"{value:,}".replace(",", "\u2009")
    v = float(value)  # type: ignore[arg-type]
    if not math.isfinite(v):
        return "n/a"
    return f"{v:.{digits}g}"


def num(value: object, *, key: str, digits: int = 4, suffix: str = "") -> str:
    """A number as ``<span data-key=… data-value=…>`` so that tests and scripts can read it back.

    ``data-value`` holds ``repr`` of the exact value; the text shows :func:`fmt` plus ``suffix``.
    """
    raw = "" if value is None else repr(value if isinstance(value, (int, str)) else float(value))  # type: ignore[arg-type]
    return (f'<span class="num" data-key="{esc(key)}" data-value="{esc(raw)}">'
            f"{esc(fmt(value, digits))}{esc(suffix)}</span>")


def table(header: Sequence[str], rows: Iterable[Sequence[str]], *, numeric: Sequence[bool] = (),
          caption: str = "", attrs: str = "") -> str:
    """A table; ``header`` is plain text, ``rows`` hold HTML; ``numeric[k]`` right-aligns column k."""
    al = list(numeric) + [False] * (len(header) - len(numeric))
    head = "".join(f'<th{" class=n" if al[k] else ""}>{esc(h)}</th>' for k, h in enumerate(header))
    body = "".join(
        "<tr>" + "".join(f'<td{" class=n" if al[k] else ""}>{c}</td>' for k, c in enumerate(r)) + "</tr>"
        for r in rows
    )
    cap = f"<caption>{esc(caption)}</caption>" if caption else ""
    return f"<table {attrs}>{cap}<thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"


def kv_table(rows: Iterable[tuple[str, str]], *, attrs: str = "") -> str:
    """A two-column table: plain-text label, HTML value."""
    body = "".join(f"<tr><th>{esc(k)}</th><td>{v}</td></tr>" for k, v in rows)
    return f"<table {attrs}><tbody>{body}</tbody></table>"


def png_size(png: bytes) -> tuple[int, int]:
    """``(width, height)`` from a PNG's header; ValueError if ``png`` is not a PNG."""
    if png[:8] != b"\x89PNG\r\n\x1a\n" or png[12:16] != b"IHDR":
        raise ValueError("not a PNG image")
    w, h = struct.unpack(">II", png[16:24])
    return int(w), int(h)


def figure(png: bytes, *, fig_id: str, alt: str, caption: str) -> str:
    """An inline PNG figure; ``caption`` is HTML. The image keeps its size in CSS px (max 100%)."""
    w, h = png_size(png)
    data = base64.b64encode(png).decode("ascii")
    return (f'<figure id="{esc(fig_id)}"><img src="data:image/png;base64,{data}" width="{w}" '
            f'height="{h}" alt="{esc(alt)}"><figcaption>{caption}</figcaption></figure>')


def thumbs(items: Sequence[tuple[bytes, str, str]]) -> str:
    """Small inline PNGs side by side, each ``(png, alt, caption_html)``."""
    cells = []
    for png, alt, cap in items:
        w, h = png_size(png)
        data = base64.b64encode(png).decode("ascii")
        cells.append(f'<figure class="thumb"><img src="data:image/png;base64,{data}" width="{w}" '
                     f'height="{h}" alt="{esc(alt)}"><figcaption>{cap}</figcaption></figure>')
    return f'<div class="thumbs">{"".join(cells)}</div>'


def note(text_html: str) -> str:
    return f'<p class="note">{text_html}</p>'


def section(sec_id: str, title: str, body: str) -> str:
    return f'<section id="{esc(sec_id)}"><h2>{esc(title)}</h2>{body}</section>'


def page(*, title: str, subtitle: str, sections: Sequence[tuple[str, str, str]], footer: str) -> str:
    """The whole document; ``sections`` are ``(id, title, body_html)`` in reading order."""
    nav = "".join(f'<a href="#{esc(i)}">{esc(t)}</a>' for i, t, _ in sections)
    body = "".join(section(i, t, b) for i, t, b in sections)
    return (
        '<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">'
        '<meta name="viewport" content="width=device-width, initial-scale=1">'
        f"<title>{esc(title)}</title><style>{_CSS}</style></head><body>"
        f"<header><h1>{esc(title)}</h1><p>{subtitle}</p><nav>{nav}</nav></header>"
        f"<main>{body}<footer>{footer}</footer></main></body></html>\n"
    )
