"""The experiment page in a real headless browser (Debian's chromium): every image loads, the table is there."""

from __future__ import annotations

import shutil
import subprocess
from html.parser import HTMLParser

import numpy as np
import pytest

from mvfm.experiments.page import markdown_table_html, write_page

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
needs_chromium = pytest.mark.skipif(
    CHROMIUM is None, reason="no chromium binary: install Debian's browser with `apt-get install -y chromium` "
                             "(.ci/run does this as root)")
TABLE = """| model | SPL (%) | SR (%) |
|:---|---:|---:|
| A | 10.1 ± 1.0 | 20.0 ± 2.0 |
| D | 12.3 ± 0.5 | 24.0 ± 1.0 |"""


class _Dom(HTMLParser):
    """The rendered DOM's images (their attributes), the body's attributes and the table cells."""

    def __init__(self) -> None:
        super().__init__()
        self.images: list[dict[str, str]] = []
        self.body: dict[str, str] = {}
        self.cells: list[str] = []
        self._cell = False

    def handle_starttag(self, tag, attrs):
        if tag == "img":
            self.images.append(dict(attrs))
        elif tag == "body":
            self.body = dict(attrs)
        elif tag in ("td", "th"):
            self._cell = True
            self.cells.append("")

    def handle_endtag(self, tag):
        if tag in ("td", "th"):
            self._cell = False

    def handle_data(self, data):
        if self._cell:
            self.cells[-1] += data


def _png(path, seed: int) -> str:
    import cv2

    image = np.random.default_rng(seed).integers(0, 255, (40, 60, 3), dtype=np.uint8)
    assert cv2.imwrite(str(path), image)
    return path.name


def _browse(page: str, profile) -> _Dom:
    """The DOM after the page's scripts ran (virtual time lets every image load or fail first)."""
    out = subprocess.run(
        [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--no-first-run", f"--user-data-dir={profile}",
         "--virtual-time-budget=10000", "--dump-dom", f"file://{page}"],
        capture_output=True, text=True, timeout=120, check=True)
    dom = _Dom()
    dom.feed(out.stdout)
    assert dom.body, f"chromium returned no page:\n{out.stdout[:500]}\n{out.stderr[-2000:]}"
    return dom


def _sections(tmp_path, images):
    return [
        {"heading": "Table I", "text": "SPL and SR on the test episodes.", "markdown_table": TABLE},
        {"heading": "Figures", "images": images},
    ]


@needs_chromium
def test_every_image_loads_and_the_table_is_there(tmp_path):
    site = tmp_path / "site"
    (site / "figures").mkdir(parents=True)
    images = [f"figures/{_png(site / 'figures' / 'fig4.png', 0)}", _png(site / "fig5.png", 1)]
    page = write_page(str(site), "sweep demo", _sections(tmp_path, images))
    text = open(page, encoding="utf-8").read()
    assert "http" not in text and "<script src" not in text and "<link" not in text  # nothing external
    dom = _browse(page, tmp_path / "profile")
    assert [img["src"] for img in dom.images] == images
    assert [img.get("data-loaded") for img in dom.images] == ["1", "1"], dom.images
    assert dom.body.get("data-images-loaded") == "2" and dom.body.get("data-images-failed") == "0"
    assert dom.cells[:3] == ["model", "SPL (%)", "SR (%)"]
    assert dom.cells[3:] == ["A", "10.1 ± 1.0", "20.0 ± 2.0", "D", "12.3 ± 0.5", "24.0 ± 1.0"]


@needs_chromium
def test_a_broken_image_is_reported_as_not_loaded(tmp_path):
    site = tmp_path / "site"
    site.mkdir()
    good = _png(site / "fig3.png", 2)
    page = write_page(str(site), "broken", _sections(tmp_path, [good, "figures/missing.png"]))
    dom = _browse(page, tmp_path / "profile")
    assert [img.get("data-loaded") for img in dom.images] == ["1", "0"], dom.images
    assert dom.body.get("data-images-failed") == "1"


def test_markdown_tables_keep_alignment_and_escape_cells():
    table = markdown_table_html("| a | b |\n|---|:---:|\n| <x> | a \\| b |")
    assert '<th class="center">b</th>' in table and "<td>&lt;x&gt;</td>" in table
    assert '<td class="center">a | b</td>' in table


def test_page_refuses_what_it_cannot_show(tmp_path):
    with pytest.raises(ValueError, match="GitHub-markdown table"):
        write_page(str(tmp_path), "t", [{"markdown_table": "not a table"}])
    with pytest.raises(ValueError, match="relative"):
        write_page(str(tmp_path), "t", [{"images": ["/abs/fig.png"]}])
    with pytest.raises(ValueError, match="unknown section keys"):
        write_page(str(tmp_path), "t", [{"heading": "x", "image": "fig.png"}])


def test_facts_captions_and_right_aligned_numbers(tmp_path):
    site = tmp_path / "site"
    site.mkdir()
    image = _png(site / "fig3.png", 3)
    page = open(write_page(str(site), "t", [
        {"heading": "What was run", "facts": [("config", "configs/compare.yaml"), ("cpu", "<x86>")]},
        {"markdown_table": TABLE, "caption": "Mean ± std over seeds."},
        {"images": [image], "captions": ["Fig. 3: SR while training."]}]), encoding="utf-8").read()
    assert '<dl class="facts"><dt>config</dt><dd>configs/compare.yaml</dd><dt>cpu</dt><dd>&lt;x86&gt;</dd></dl>' in page
    assert '<td class="num">10.1 ± 1.0</td>' in page and '<p class="caption">Mean ± std over seeds.</p>' in page
    assert "<figcaption>Fig. 3: SR while training. (fig3.png)</figcaption>" in page
    with pytest.raises(ValueError, match="one caption per image"):
        write_page(str(site), "t", [{"images": [image], "captions": ["a", "b"]}])
