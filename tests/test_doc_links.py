"""Every relative link in README.md, docs/ and the plugins' READMEs names a file or folder that exists."""

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
LINK = re.compile(r"\[[^\]]*\]\(([^)\s]+)\)")


def markdown_files() -> list[Path]:
    return [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md")), *sorted(ROOT.glob("plugins/*/README.md")),
            *sorted(ROOT.glob("pretrain/*.md"))]


def broken_links(path: Path) -> list[str]:
    text = re.sub(r"```.*?```", "", path.read_text(), flags=re.S)  # links in code blocks are no links
    out = []
    for target in LINK.findall(text):
        if re.match(r"^[a-z]+:", target) or target.startswith("#"):
            continue  # a URL or an anchor of the same page
        file = target.split("#", 1)[0]
        if not (path.parent / file).exists():
            out.append(target)
    return out


def test_the_link_finder_sees_links(tmp_path):
    page = tmp_path / "page.md"
    page.write_text("[a](a.md) [b](https://x.org) [c](#here) [d](d.md#part)\n```\n[e](e.md)\n```\n")
    (tmp_path / "a.md").write_text("")
    assert broken_links(page) == ["d.md#part"]


def test_relative_links_in_the_documentation_resolve():
    files = markdown_files()
    assert len(files) > 10
    broken = {str(p.relative_to(ROOT)): b for p in files if (b := broken_links(p))}
    assert not broken, broken
