"""The report's ``index.html``: one self-contained page that links every output relatively.

The page has no scripts and no external resources: a style block, headings, tables, the
figures (``<img>`` of the PNGs, linking to the SVGs), the overlays and a list of the
exports, all by paths relative to the page, so that the folder can be moved or zipped.
Markdown tables written by :mod:`fluorotrack.evaluation.tables` are turned into HTML
tables by :func:`markdown_to_html` (headings, pipe tables, bullet lists and paragraphs:
the subset those tables use).
"""

from __future__ import annotations

import html
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from fluorotrack.io._files import atomic_write_text

_STYLE = """
body { font-family: system-ui, sans-serif; margin: 1.5em auto; max-width: 1400px;
       padding: 0 1em; color: #222; }
h1 { font-size: 1.6em; } h2 { font-size: 1.3em; border-bottom: 1px solid #ccc; }
table { border-collapse: collapse; margin: 0.6em 0; font-size: 0.9em; }
th, td { border: 1px solid #bbb; padding: 0.25em 0.6em; text-align: right; }
th:first-child, td:first-child { text-align: left; }
th { background: #f0f0f0; }
img { max-width: 100%; border: 1px solid #ddd; }
.grid { display: flex; flex-wrap: wrap; gap: 1em; }
.grid figure { margin: 0; flex: 1 1 560px; }
figcaption { font-size: 0.85em; color: #555; }
li.sub { margin-left: 1.5em; list-style: circle; }
.thumbs img { width: 320px; }
code { background: #f4f4f4; padding: 0 0.2em; }
"""


def _rel(path: str | os.PathLike[str], root: Path) -> str:
    return html.escape(Path(os.path.relpath(Path(path), root)).as_posix(), quote=True)


def _inline(text: str) -> str:
    out = html.escape(text)
    parts = out.split("``")
    if len(parts) > 1:
        out = "".join(f"<code>{p}</code>" if i % 2 else p for i, p in enumerate(parts))
    return out


def markdown_to_html(text: str) -> str:
    """Convert the Markdown subset of the evaluation tables to HTML.

    Handles ``#`` headings, pipe tables (header, separator, rows), ``-`` bullet lists (one
    level of nesting by two-space indent) and plain paragraphs; everything is escaped.
    """
    out: list[str] = []
    lines = text.splitlines()
    i = 0
    while i < len(lines):
        line = lines[i]
        stripped = line.strip()
        if not stripped:
            i += 1
        elif stripped.startswith("#"):
            level = min(len(stripped) - len(stripped.lstrip("#")) + 1, 6)
            out.append(f"<h{level}>{_inline(stripped.lstrip('#').strip())}</h{level}>")
            i += 1
        elif stripped.startswith("|"):
            rows = []
            while i < len(lines) and lines[i].strip().startswith("|"):
                rows.append([c.strip() for c in lines[i].strip().strip("|").split("|")])
                i += 1
            body = [r for r in rows[1:] if not all(set(c) <= set("-: ") for c in r)]
            head = "".join(f"<th>{_inline(c)}</th>" for c in rows[0])
            cells = "".join(
                "<tr>" + "".join(f"<td>{_inline(c)}</td>" for c in r) + "</tr>" for r in body
            )
            out.append(f"<table><thead><tr>{head}</tr></thead><tbody>{cells}</tbody></table>")
        elif stripped.startswith("- "):
            items: list[str] = []
            while i < len(lines) and lines[i].strip().startswith("- "):
                nested = lines[i].startswith("  ")
                content = _inline(lines[i].strip()[2:])
                tag = '<li class="sub">' if nested else "<li>"
                items.append(f"{tag}{content}</li>")
                i += 1
            out.append("<ul>" + "".join(items) + "</ul>")
        else:
            para = []
            while i < len(lines) and lines[i].strip() and lines[i].strip()[0] not in "#|-":
                para.append(lines[i].strip())
                i += 1
            out.append(f"<p>{_inline(' '.join(para))}</p>")
    return "\n".join(out)


@dataclass
class Section:
    """One section of the page.

    Attributes
    ----------
    title : str
        Heading.
    html : str
        Body (already HTML; use :func:`markdown_to_html` or :func:`figures_html`).
    """

    title: str
    html: str


@dataclass
class Page:
    """The content of ``index.html``.

    Attributes
    ----------
    title : str
        Page title.
    intro : list of (str, str)
        Key-value facts shown first (trial, frames, bones, ...).
    sections : list of Section
        The sections in order.
    """

    title: str
    intro: list[tuple[str, str]] = field(default_factory=list)
    sections: list[Section] = field(default_factory=list)


def figures_html(
    root: Path, figures: Sequence[tuple[Path, str]], *, thumbs: bool = False
) -> str:
    """HTML of figures: each PNG shown, linked to its SVG when one exists (else to itself)."""
    items = []
    for png, caption in figures:
        svg = png.with_suffix(".svg")
        target = svg if svg.exists() else png
        items.append(
            f'<figure><a href="{_rel(target, root)}"><img src="{_rel(png, root)}" '
            f'alt="{html.escape(caption, quote=True)}"></a>'
            f"<figcaption>{html.escape(caption)}</figcaption></figure>"
        )
    cls = "grid thumbs" if thumbs else "grid"
    return f'<div class="{cls}">' + "".join(items) + "</div>"


def links_html(root: Path, files: Sequence[tuple[Path, str]]) -> str:
    """HTML list of links to files, with a description each."""
    items = [
        f'<li><a href="{_rel(p, root)}">{html.escape(Path(p).name)}</a> – {html.escape(d)}</li>'
        for p, d in files
    ]
    return "<ul>" + "".join(items) + "</ul>"


def write_index(path: str | os.PathLike[str], page: Page) -> Path:
    """Write ``page`` as a standalone HTML file at ``path``; return the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    intro = "".join(
        f"<tr><th>{html.escape(k)}</th><td>{html.escape(v)}</td></tr>" for k, v in page.intro
    )
    body = [
        f"<h1>{html.escape(page.title)}</h1>",
        f"<table>{intro}</table>" if intro else "",
    ]
    for section in page.sections:
        body.append(f"<section><h2>{html.escape(section.title)}</h2>\n{section.html}</section>")
    text = (
        "<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n"
        f"<title>{html.escape(page.title)}</title>\n<style>{_STYLE}</style>\n</head>\n"
        "<body>\n" + "\n".join(body) + "\n</body>\n</html>\n"
    )
    atomic_write_text(path, text)
    return path
