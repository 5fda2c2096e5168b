"""Check a built HTML site offline: every link, image, script and stylesheet it references is a
file of the site, every `#anchor` exists on its page, and nothing points outside the site.

Sphinx's own linkcheck fetches external links over the network; this reads the files alone.
Usage: python check_links.py HTML_DIR (exit 1 and one line per broken reference).
"""

from __future__ import annotations

import sys
from html.parser import HTMLParser
from pathlib import Path
from urllib.parse import unquote, urlsplit

REFERENCING = {"a": "href", "link": "href", "img": "src", "script": "src", "iframe": "src", "source": "src"}


class Page(HTMLParser):
    """The ids a page defines and the references it makes."""

    def __init__(self) -> None:
        super().__init__(convert_charrefs=True)
        self.ids: set[str] = set()
        self.refs: list[str] = []

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        a = dict(attrs)
        for key in ("id", "name"):
            if a.get(key):
                self.ids.add(str(a[key]))
        ref = a.get(REFERENCING.get(tag, ""))
        if ref:
            self.refs.append(ref)


def parse(path: Path) -> Page:
    page = Page()
    page.feed(path.read_text(errors="replace"))
    return page


def broken_links(root: Path) -> list[str]:
    root = root.resolve()
    pages = {p: parse(p) for p in sorted(root.rglob("*.html"))}
    bad = []
    for path, page in pages.items():
        here = path.relative_to(root)
        for ref in page.refs:
            parts = urlsplit(ref)
            if parts.scheme or parts.netloc:
                if parts.scheme != "data":
                    bad.append(f"{here}: {ref}: points outside the site")
                continue
            target = (path.parent / unquote(parts.path)).resolve() if parts.path else path
            if target.is_dir():
                target = target / "index.html"
            if root not in target.parents and target != root:
                bad.append(f"{here}: {ref}: points outside the site")
            elif not target.is_file():
                bad.append(f"{here}: {ref}: no such file")
            elif parts.fragment and target.suffix == ".html":
                ids = pages[target].ids if target in pages else parse(target).ids
                if unquote(parts.fragment) not in ids:
                    bad.append(f"{here}: {ref}: no anchor #{parts.fragment} in {target.relative_to(root)}")
    return bad


def main(argv: list[str]) -> int:
    if len(argv) != 1 or not Path(argv[0]).is_dir():
        print("usage: check_links.py HTML_DIR", file=sys.stderr)
        return 2
    bad = broken_links(Path(argv[0]))
    for line in bad:
        print(f"check_links: {line}", file=sys.stderr)
    print(f"check_links: {len(bad)} broken of the references in {argv[0]}")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
