"""The docs hang together: every relative link resolves, and every page under docs/ (notes
included) can be reached from README.md by following links, so none is orphaned."""
from __future__ import annotations

import re
from pathlib import Path
from urllib.parse import unquote

ROOT = Path(__file__).resolve().parent.parent
# [text](target) and [text](target "title"); images too. Code spans are taken out first, so a
# link shown as an example inside backticks is not followed.
LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)")
CODE = re.compile(r"```.*?```|`[^`\n]*`", re.S)


def _links(page: Path) -> list[str]:
    text = CODE.sub("", page.read_text(encoding="utf-8"))
    return [t for t in LINK.findall(text) if not re.match(r"[a-z][a-z0-9+.-]*:", t)]


def _target(page: Path, link: str) -> Path | None:
    path = unquote(link.split("#")[0])
    return (page.parent / path).resolve() if path else None


def _pages() -> list[Path]:
    return [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md")), ROOT / "bench" / "README.md"]


def test_every_relative_link_resolves():
    broken = [f"{page.relative_to(ROOT)}: {link}" for page in _pages() for link in _links(page)
              if (target := _target(page, link)) is not None and not target.exists()]
    assert broken == [], "\n".join(broken)


def test_every_docs_page_is_linked_from_the_readme_or_a_linked_page():
    seen, todo = set(), [(ROOT / "README.md").resolve()]
    while todo:
        page = todo.pop()
        if page in seen:
            continue
        seen.add(page)
        for link in _links(page):
            target = _target(page, link)
            if target is not None and target.is_dir():
                target = target / "README.md"
            if target is not None and target.suffix == ".md" and target.is_file():
                todo.append(target)
    orphans = sorted(str(p.relative_to(ROOT)) for p in (ROOT / "docs").rglob("*.md")
                     if p.resolve() not in seen)
    assert orphans == [], f"linked from nowhere: {orphans}"
