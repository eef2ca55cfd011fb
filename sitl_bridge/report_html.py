"""One self-contained ``report.html`` per report, written the same way for every command.

``run``, ``evaluate``, ``campaign`` and ``replay`` write their report as Markdown
(``report.md``, ``summary.md``) with PNG figures beside it. :func:`write_html_report` turns
that Markdown into one HTML file that needs nothing else: every figure embedded as a base64
PNG, the tables as HTML tables, the notes as text, no script, no style sheet or font from
elsewhere. It opens the same from an e-mail attachment, a CI artefact or a copied folder.

The Markdown it reads is the subset those reports use: ``#`` headings, paragraphs, ``-``
lists, pipe tables, inline ``code``, ``**bold**``, ``*em*`` and ``[text](target)`` links. A
link to a PNG in the report's folder becomes the embedded figure (its text the caption);
other links are kept as links.
"""

from __future__ import annotations

import base64
import html
import logging
import os
import re
from collections.abc import Iterable, Sequence
from pathlib import Path

log = logging.getLogger(__name__)

#: The page's only style: inline, so the file is self-contained.
STYLE = """
body { font-family: system-ui, sans-serif; max-width: 1100px; margin: 2em auto; padding: 0 1em; color: #222;
       line-height: 1.45; }
h1 { font-size: 1.6em; } h2 { font-size: 1.3em; margin-top: 1.6em; border-bottom: 1px solid #ddd; }
table { border-collapse: collapse; margin: 0.8em 0; font-size: 0.88em; display: block; overflow-x: auto; }
th, td { border: 1px solid #ccc; padding: 0.25em 0.5em; text-align: right; white-space: nowrap; }
th:first-child, td:first-child { text-align: left; }
th { background: #f2f2f2; }
code, pre { background: #f5f5f5; padding: 0 0.2em; }
pre { padding: 0.6em; overflow-x: auto; }
figure { margin: 1em 0; } figure img { max-width: 100%; height: auto; border: 1px solid #eee; }
figcaption { font-size: 0.9em; color: #555; }
footer { margin-top: 3em; font-size: 0.8em; color: #777; }
"""

_LINK = re.compile(r"\[([^\]]*)\]\(([^)\s]+)\)")
_CODE = re.compile(r"`([^`]+)`")
_BOLD = re.compile(r"\*\*(.+?)\*\*")
_EM = re.compile(r"(?<![\w*])\*(?!\s)(.+?)(?<!\s)\*(?![\w*])")


def _inline(text: str) -> str:
    """Escape ``text`` and render code spans, bold, emphasis and (non-figure) links."""
    out: list[str] = []
    pos = 0
    for m in _CODE.finditer(text):  # code spans first: nothing inside them is markup
        out.append(_inline_plain(text[pos : m.start()]))
        out.append(f"<code>{html.escape(m.group(1))}</code>")
        pos = m.end()
    out.append(_inline_plain(text[pos:]))
    return "".join(out)


def _inline_plain(text: str) -> str:
    parts: list[str] = []
    pos = 0
    for m in _LINK.finditer(text):
        parts.append(_emphasis(html.escape(text[pos : m.start()])))
        href = m.group(2)
        safe = href if re.match(r"^(https?:|#|[\w./-]+$)", href) else "#"
        parts.append(f'<a href="{html.escape(safe)}">{_emphasis(html.escape(m.group(1)))}</a>')
        pos = m.end()
    parts.append(_emphasis(html.escape(text[pos:])))
    return "".join(parts)


def _emphasis(escaped: str) -> str:
    return _EM.sub(r"<em>\1</em>", _BOLD.sub(r"<strong>\1</strong>", escaped))


def _cells(line: str) -> list[str]:
    body = line.strip()
    if body.startswith("|"):
        body = body[1:]
    if body.endswith("|"):
        body = body[:-1]
    return [c.strip() for c in body.split("|")]


def _is_rule(line: str) -> bool:
    return bool(re.fullmatch(r"\|?\s*:?-{2,}:?\s*(\|\s*:?-{2,}:?\s*)*\|?", line.strip()))


def _figure(path: Path, caption: str) -> str:
    data = base64.b64encode(path.read_bytes()).decode("ascii")
    cap = _inline(caption)
    return (f'<figure><img alt="{html.escape(path.name)}" src="data:image/png;base64,{data}">'
            f"<figcaption>{html.escape(path.name)}: {cap}</figcaption></figure>")  # fmt: skip


def _figure_link(line: str, folder: Path) -> tuple[Path, str] | None:
    """``- [name.png](name.png): caption`` (or a bare link line) naming a PNG in ``folder``."""
    m = re.fullmatch(r"\s*(?:[-*]\s+)?\[([^\]]*)\]\(([^)\s]+\.png)\)\s*:?\s*(.*)", line)
    if not m:
        return None
    target = Path(m.group(2))
    if target.is_absolute() or ".." in target.parts:
        return None
    path = folder / target
    if not path.is_file():
        return None
    return path, m.group(3) or m.group(1)


def _continues(lines: list[str], i: int) -> bool:
    """Line ``i`` continues a list item (indented, not empty, not a new item)."""
    return i < len(lines) and lines[i].startswith("  ") and bool(lines[i].strip()) and not re.match(r"^[-*]\s+", lines[i].strip())


def markdown_to_html(text: str, folder: Path, embedded: set[Path] | None = None) -> str:
    """The HTML body of the report's Markdown ``text``; PNG links into ``folder`` become embedded figures.

    ``embedded`` collects the figures embedded (to leave them out of a later figure list).
    """
    lines = text.splitlines()
    out: list[str] = []
    i = 0
    para: list[str] = []
    embedded = embedded if embedded is not None else set()

    def flush() -> None:
        if para:
            out.append(f"<p>{_inline(' '.join(para))}</p>")
            para.clear()

    while i < len(lines):
        line = lines[i]
        stripped = line.strip()
        fig = _figure_link(line, folder)
        if not stripped:
            flush()
            i += 1
        elif stripped.startswith("```"):
            flush()
            j = i + 1
            while j < len(lines) and not lines[j].strip().startswith("```"):
                j += 1
            out.append("<pre>" + html.escape("\n".join(lines[i + 1 : j])) + "</pre>")
            i = j + 1
        elif m := re.match(r"^(#{1,6})\s+(.*)", stripped):
            flush()
            level = len(m.group(1))
            out.append(f"<h{level}>{_inline(m.group(2))}</h{level}>")
            i += 1
        elif fig is not None:
            flush()
            out.append(_figure(*fig))
            embedded.add(fig[0].resolve())
            i += 1
        elif stripped.startswith("|") and i + 1 < len(lines) and _is_rule(lines[i + 1]):
            flush()
            head = _cells(stripped)
            rows = []
            j = i + 2
            while j < len(lines) and lines[j].strip().startswith("|"):
                rows.append(_cells(lines[j]))
                j += 1
            out.append("<table><thead><tr>" + "".join(f"<th>{_inline(c)}</th>" for c in head) + "</tr></thead><tbody>")
            for r in rows:
                out.append("<tr>" + "".join(f"<td>{_inline(c)}</td>" for c in r) + "</tr>")
            out.append("</tbody></table>")
            i = j
        elif re.match(r"^[-*]\s+", stripped):
            flush()
            items = []
            while i < len(lines) and re.match(r"^[-*]\s+", lines[i].strip()) and _figure_link(lines[i], folder) is None:
                item = [re.sub(r"^[-*]\s+", "", lines[i].strip())]
                i += 1
                while _continues(lines, i):
                    item.append(lines[i].strip())
                    i += 1
                items.append(f"<li>{_inline(' '.join(item))}</li>")
            out.append("<ul>" + "".join(items) + "</ul>")
        else:
            para.append(stripped)
            i += 1
    flush()
    return "\n".join(out)


def render_html(title: str, markdown: str, folder: Path, figures: Iterable[tuple[Path, str]] = ()) -> str:
    """The whole page: the Markdown's body, then the ``figures`` it did not embed already."""
    embedded: set[Path] = set()
    body = markdown_to_html(markdown, Path(folder), embedded)
    rest = [(Path(p), c) for p, c in figures if Path(p).is_file() and Path(p).resolve() not in embedded]
    if rest:
        body += "\n<h2>Figures</h2>\n" + "\n".join(_figure(p, c) for p, c in rest)
    return (
        "<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n"
        "<meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">\n"
        f"<title>{html.escape(title)}</title>\n<style>{STYLE}</style>\n</head>\n<body>\n{body}\n"
        "<footer>Written by sitl-bridge; self-contained (figures embedded).</footer>\n</body>\n</html>\n"
    )


def write_html_report(
    path: str | os.PathLike[str], title: str, markdown: str, figures: Sequence[tuple[Path, str]] = ()
) -> Path:
    """Write ``report.html`` at ``path`` from the report's Markdown (figures from ``path``'s folder).

    Replaced atomically (written beside, then renamed). Never raises for a figure that is
    missing: it is left out and said in the log.

    Parameters
    ----------
    path : path
        The HTML file to write.
    title : str
        The page title.
    markdown : str
        The report's Markdown (``report.md``'s text).
    figures : sequence of (Path, str)
        More figures (path, caption) to embed after the text, if the text does not link them.

    Returns
    -------
    Path
        ``path``.
    """
    p = Path(path)
    missing = [str(f) for f, _ in figures if not Path(f).is_file()]
    if missing:
        log.warning("report.html: figures not found, left out: %s", ", ".join(missing))
    text = render_html(title, markdown, p.parent, figures)
    tmp = p.with_name(f".{p.name}.tmp")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, p)
    return p
