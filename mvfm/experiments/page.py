"""A static HTML page that puts an experiment's tables and figures together (``mvfm report``).

Self-contained: no external resource (no CDN, no JS library); images are linked by relative path, so the folder
can be copied or served as it is. A small inline script marks every ``<img>`` with ``data-loaded="1"`` once it
has loaded and ``data-loaded="0"`` when it fails, and the page's ``<body>`` with ``data-images-loaded`` /
``data-images-failed`` counts, so that a headless browser can check the page (tests/experiments/test_page.py).
"""

from __future__ import annotations

import html
import os
import re
from typing import Any

from mvfm.files import atomic_write_text

SECTION_KEYS = ("heading", "facts", "text", "markdown_table", "caption", "images", "captions")

_SCRIPT = """
(function () {
  function mark(img, ok) {
    img.setAttribute("data-loaded", ok ? "1" : "0");
    var all = document.images, loaded = 0, failed = 0;
    for (var i = 0; i < all.length; i++) {
      var s = all[i].getAttribute("data-loaded");
      if (s === "1") loaded++; else if (s === "0") failed++;
    }
    document.body.setAttribute("data-images-loaded", loaded);
    document.body.setAttribute("data-images-failed", failed);
  }
  var imgs = document.images;
  for (var i = 0; i < imgs.length; i++) {
    (function (img) {
      if (img.complete) { mark(img, img.naturalWidth > 0); return; }
      img.addEventListener("load", function () { mark(img, img.naturalWidth > 0); });
      img.addEventListener("error", function () { mark(img, false); });
    })(imgs[i]);
  }
})();
"""

_STYLE = """
body { font-family: sans-serif; max-width: 1200px; margin: 2em auto; padding: 0 1em; color: #222; }
table { border-collapse: collapse; margin: 1em 0; }
th, td { border: 1px solid #bbb; padding: 0.3em 0.7em; }
th { background: #eee; }
td.num, th.num { text-align: right; }
td.center, th.center { text-align: center; }
figure { margin: 1em 0; }
figcaption, p.caption { font-size: 0.9em; color: #444; }
dl.facts { display: grid; grid-template-columns: max-content auto; gap: 0.2em 1em; }
dl.facts dt { font-weight: bold; }
dl.facts dd { margin: 0; }
img { max-width: 100%; }
"""


def _cells(line: str) -> list[str]:
    line = line.strip()
    if line.startswith("|"):
        line = line[1:]
    if line.endswith("|") and not line.endswith("\\|"):
        line = line[:-1]
    return [c.strip().replace("\\|", "|") for c in re.split(r"(?<!\\)\|", line)]


def markdown_table_html(table: str) -> str:
    """A GitHub-markdown table (header row, ``---`` row with optional ``:`` alignment, body rows) as HTML.

    Raises ValueError when the text is not such a table.
    """
    lines = [ln for ln in table.strip().splitlines() if ln.strip()]
    if len(lines) < 2 or not re.fullmatch(r"\|?\s*:?-{3,}:?\s*(\|\s*:?-{3,}:?\s*)*\|?", lines[1].strip()):
        raise ValueError("markdown_table must be a GitHub-markdown table: a header row, then a row like "
                         f"'|---|---:|', then the body; got {table[:80]!r}")
    header = _cells(lines[0])
    align = []
    for spec in _cells(lines[1]):
        right, left = spec.endswith(":"), spec.startswith(":")
        align.append("center" if left and right else "num" if right else "")
    align += [""] * (len(header) - len(align))

    def row(cells: list[str], tag: str) -> str:
        cells = cells + [""] * (len(header) - len(cells))
        parts = []
        for i, cell in enumerate(cells[: len(header)]):
            cls = f' class="{align[i]}"' if align[i] else ""
            parts.append(f"<{tag}{cls}>{html.escape(cell)}</{tag}>")
        return "<tr>" + "".join(parts) + "</tr>"

    body = "\n".join(row(_cells(ln), "td") for ln in lines[2:])
    return f"<table>\n<thead>{row(header, 'th')}</thead>\n<tbody>\n{body}\n</tbody>\n</table>"


def _text_html(text: str) -> str:
    paragraphs = [p.strip() for p in re.split(r"\n\s*\n", text) if p.strip()]
    return "\n".join(f"<p>{html.escape(p)}</p>" for p in paragraphs)


def _section_html(section: dict[str, Any]) -> str:
    unknown = sorted(set(section) - set(SECTION_KEYS))
    if unknown:
        raise ValueError(f"unknown section keys {unknown}; a section has {', '.join(SECTION_KEYS)}")
    images = [str(i) for i in section.get("images") or []]
    captions = [str(c) for c in section.get("captions") or []]
    if captions and len(captions) != len(images):
        raise ValueError(f"captions must give one caption per image ({len(images)} images, {len(captions)} captions)")
    parts = []
    if section.get("heading"):
        parts.append(f"<h2>{html.escape(str(section['heading']))}</h2>")
    if section.get("facts"):
        facts = "".join(f"<dt>{html.escape(str(k))}</dt><dd>{html.escape(str(v))}</dd>" for k, v in section["facts"])
        parts.append(f'<dl class="facts">{facts}</dl>')
    if section.get("text"):
        parts.append(_text_html(str(section["text"])))
    if section.get("markdown_table"):
        parts.append(markdown_table_html(str(section["markdown_table"])))
    if section.get("caption"):
        parts.append(f'<p class="caption">{html.escape(str(section["caption"]))}</p>')
    for i, image in enumerate(images):
        if os.path.isabs(image) or "://" in image:
            raise ValueError(f"images are linked by a path relative to the page's folder, got {image!r}")
        src = html.escape(image.replace(os.sep, "/"), quote=True)
        caption = html.escape(captions[i]) + f" ({src})" if captions else src
        parts.append(f'<figure><img src="{src}" alt="{src}" data-loaded="">'
                     f"<figcaption>{caption}</figcaption></figure>")
    return "<section>\n" + "\n".join(parts) + "\n</section>"


def write_page(out_dir: str, title: str, sections: list[dict]) -> str:
    """Write ``out_dir/index.html``: ``title``, then each section in order; the page's path.

    Args:
        out_dir: the page's folder (created); image paths are relative to it.
        title: the page's title and top heading.
        sections: dicts with any of ``heading`` (str), ``facts`` ((label, value) pairs, shown as a list of
            definitions), ``text`` (str; blank lines separate paragraphs), ``markdown_table`` (a GitHub-markdown
            table, shown as an HTML ``<table>``; ``---:`` columns right-aligned), ``caption`` (str, under the
            table), ``images`` (paths relative to ``out_dir``) and ``captions`` (one str per image), shown in that
            order.
    """
    body = "\n".join(_section_html(s) for s in sections)
    page = (
        "<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n"
        f"<title>{html.escape(title)}</title>\n<style>{_STYLE}</style>\n</head>\n<body>\n"
        f"<h1>{html.escape(title)}</h1>\n{body}\n<script>{_SCRIPT}</script>\n</body>\n</html>\n"
    )
    path = os.path.join(out_dir, "index.html")
    atomic_write_text(path, page)
    return path
