"""A small document model of the reproduction report, rendered as Markdown or as HTML.

The report (:mod:`ampc.experiments.report`) is built once as a list of blocks and then
rendered twice: :func:`render_markdown` gives ``report.md``, :func:`render_html` a
self-contained ``report.html``. Rendering from the same structured content (instead of
converting Markdown text) keeps the two files in step and leaves no Markdown parser to
trust: every piece of text passes through :func:`html.escape` exactly once, so a
controller name, an error message or a claim can contain ``<``, ``&`` or ``"`` without
becoming markup.

Inside
------
* inline content: plain ``str``, :class:`Strong`, :class:`Code`, :class:`Link`; a run of
  them is a tuple (:data:`Inline`);
* blocks: :class:`Heading`, :class:`Paragraph`, :class:`BulletList` (of
  :class:`ListItem`, nested), :class:`Table`, :class:`Figure`;
* :func:`render_markdown`, :func:`render_html`.

The HTML needs no network access: the style sheet is inline, there is no script and no
font, every figure is embedded as a ``data:`` URI read from the results folder, and a
``Content-Security-Policy`` meta tag forbids the browser to load anything else. Links
(to ``docs/reproduction.md``) stay relative links; a link whose target names a URL
scheme is written as text, not as a link.

A block may carry a ``status`` (``"clean"``, ``"unclean"``, ``"unguaranteed"``,
``"note"``, ``"holds"``, ``"partial"``, ``"fails"``, ``"unchecked"``): it becomes the
block's CSS class in HTML (green, red, amber, grey) and is ignored in Markdown.
"""

from __future__ import annotations

import base64
import html
import mimetypes
import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

__all__ = [
    "STATUSES",
    "Block",
    "BulletList",
    "Code",
    "Figure",
    "Heading",
    "Inline",
    "Link",
    "ListItem",
    "Paragraph",
    "Strong",
    "Table",
    "render_html",
    "render_markdown",
]

#: The statuses a block, a table row or a cell may carry (their CSS classes).
STATUSES: tuple[str, ...] = (
    "clean", "unclean", "unguaranteed", "note", "holds", "partial", "fails", "unchecked",
)


@dataclass(frozen=True)
class Strong:
    """Bold text (``**text**``)."""

    text: str


@dataclass(frozen=True)
class Code:
    """Inline code (```text```)."""

    text: str


@dataclass(frozen=True)
class Link:
    """A relative link ``[text](href)``."""

    text: str
    href: str


#: A run of inline content.
Inline = tuple[str | Strong | Code | Link, ...]


def _check_status(status: str | None) -> None:
    if status is not None and status not in STATUSES:
        raise ValueError(f"status must be one of {STATUSES} or None, got {status!r}")


@dataclass(frozen=True)
class Heading:
    """A section heading of ``level`` 1 (title) or 2 (one per experiment)."""

    level: int
    text: Inline
    status: str | None = None

    def __post_init__(self) -> None:
        if self.level not in (1, 2, 3):
            raise ValueError(f"Heading.level must be 1, 2 or 3, got {self.level}")
        _check_status(self.status)


@dataclass(frozen=True)
class Paragraph:
    """A paragraph of inline content."""

    text: Inline
    status: str | None = None

    def __post_init__(self) -> None:
        _check_status(self.status)


@dataclass(frozen=True)
class ListItem:
    """One bullet, optionally with a nested list."""

    text: Inline
    children: BulletList | None = None
    status: str | None = None

    def __post_init__(self) -> None:
        _check_status(self.status)


@dataclass(frozen=True)
class BulletList:
    """A bulleted list."""

    items: tuple[ListItem, ...]
    status: str | None = None

    def __post_init__(self) -> None:
        _check_status(self.status)


@dataclass(frozen=True)
class Table:
    """A table: a header row and rows of cells (inline content).

    ``row_status`` (one entry per row, or empty) and ``cell_status`` (rows of entries, or
    empty) colour rows and cells in HTML.
    """

    header: tuple[Inline, ...]
    rows: tuple[tuple[Inline, ...], ...]
    row_status: tuple[str | None, ...] = ()
    cell_status: tuple[tuple[str | None, ...], ...] = field(default=())

    def __post_init__(self) -> None:
        width = len(self.header)
        for i, row in enumerate(self.rows):
            if len(row) != width:
                raise ValueError(f"Table row {i} has {len(row)} cells, the header {width}")
        if self.row_status and len(self.row_status) != len(self.rows):
            raise ValueError("Table.row_status needs one entry per row")
        if self.cell_status and [len(r) for r in self.cell_status] != [width] * len(self.rows):
            raise ValueError("Table.cell_status needs one entry per cell")
        for status in (*self.row_status, *(s for r in self.cell_status for s in r)):
            _check_status(status)


@dataclass(frozen=True)
class Figure:
    """An image file ``src``, relative to the results folder, with its ``alt`` text."""

    alt: str
    src: str


#: One block of a report document: what both renderers (Markdown, HTML) know how to draw.
Block = Heading | Paragraph | BulletList | Table | Figure


# ------------------------------------------------------------------------------ Markdown

#: A link target that names a URL scheme (``https:``, ``javascript:``, ``C:``): never a
#: live link in either rendering.
_SCHEME = re.compile(r"^\s*[A-Za-z][A-Za-z0-9+.\-]*:")


_LINE_BREAKS = re.compile(r"[\r\n\x0b\x0c\x1c-\x1e\x85\u2028\u2029]+")
#: Characters escaped with a backslash wherever they stand in Markdown text: emphasis,
#: code, links and images, table cells, strikethrough, headings, the escape itself.
_MD_PUNCTUATION = frozenset("\\`*[]|~#")
#: Characters written as HTML entities: no raw HTML tag, comment or entity can form.
_MD_ENTITIES = {"&": "&amp;", "<": "&lt;", ">": "&gt;"}
#: A block starting with one of these would open a list, a thematic break, a setext
#: heading or an indented code block.
_BLOCK_START = re.compile(r"^(?:([-+=])|\d{1,9}([.)]))")
#: URL characters kept as they are in a link target; every other one is %-encoded.
_URL_SAFE = frozenset("ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789"
                      "-._~/#%=&?,;@+")


def _one_line(text: object) -> str:
    """``text`` with every line break a space: an inline piece never ends a block."""
    return _LINE_BREAKS.sub(" ", str(text))


def _escape_md(text: object) -> str:
    """Plain text as Markdown that renders as exactly that text (no markup forms).

    Backslash-escapes the punctuation of :data:`_MD_PUNCTUATION`, writes ``& < >`` as
    entities (no HTML passes), and escapes ``_`` unless it stands between two letters or
    digits (where it cannot open emphasis, e.g. ``J_p``).
    """
    t = _one_line(text)
    out = []
    for i, c in enumerate(t):
        if c in _MD_ENTITIES:
            out.append(_MD_ENTITIES[c])
        elif c in _MD_PUNCTUATION:
            out.append("\\" + c)
        elif c == "_" and not (0 < i < len(t) - 1 and t[i - 1].isalnum() and t[i + 1].isalnum()):
            out.append("\\_")
        else:
            out.append(c)
    return "".join(out)


def _block_md_start(line: str) -> str:
    """A rendered block line that cannot open a list, a thematic break or a code block."""
    stripped = line.lstrip(" \t")
    m = _BLOCK_START.match(stripped)
    if m is not None:
        at = m.start(1) if m.group(1) else m.start(2)
        stripped = f"{stripped[:at]}\\{stripped[at:]}"
    # leading blanks would indent the block into code: kept as character references
    return "&#32;" * (len(line) - len(line.lstrip(" \t"))) + stripped


def _url_md(href: str) -> str:
    """A link target %-encoded to the characters that need no Markdown escaping."""
    return "".join(c if c in _URL_SAFE else "".join(f"%{b:02X}" for b in c.encode("utf-8"))
                   for c in _one_line(href))


def _code_md(text: str, in_table: bool) -> str:
    """A code span that holds ``text`` verbatim (fenced by more backticks than it has)."""
    t = _one_line(text)
    if in_table:  # GFM splits cells at every unescaped pipe, inside code spans too
        t = t.replace("|", "\\|")
    runs = [len(r) for r in re.findall(r"`+", t)]
    fence = "`" * (max(runs, default=0) + 1)
    pad = " " if t.startswith(("`", " ")) or t.endswith(("`", " ")) else ""
    return f"{fence}{pad}{t}{pad}{fence}" if t else ""


def _inline_md(text: Inline, in_table: bool = False) -> str:
    parts = []
    for piece in text:
        if isinstance(piece, Strong):
            inner = _escape_md(piece.text)
            parts.append(f"**{inner}**" if inner.strip() else inner)
        elif isinstance(piece, Code):
            parts.append(_code_md(piece.text, in_table))
        elif isinstance(piece, Link):
            if _SCHEME.match(piece.href):
                # A URL or an absolute path on another drive: text, never a live reference.
                parts.append(f"{_escape_md(piece.text)} ({_code_md(piece.href, in_table)})")
            else:
                parts.append(f"[{_escape_md(piece.text)}]({_url_md(piece.href)})")
        else:
            parts.append(_escape_md(piece))
    return "".join(parts)


def _list_md(items: BulletList, depth: int = 0) -> list[str]:
    lines = []
    for item in items.items:
        lines.append(f"{'  ' * depth}- {_block_md_start(_inline_md(item.text))}")
        if item.children is not None:
            lines += _list_md(item.children, depth + 1)
    return lines


def _block_md(block: Block) -> list[str]:
    if isinstance(block, Heading):
        return [f"{'#' * block.level} {_inline_md(block.text)}"]
    if isinstance(block, Paragraph):
        return [_block_md_start(_inline_md(block.text))]
    if isinstance(block, BulletList):
        return _list_md(block)
    if isinstance(block, Table):
        header = [_inline_md(c, in_table=True) for c in block.header]
        lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
        lines += ["| " + " | ".join(_inline_md(c, in_table=True) for c in row) + " |"
                  for row in block.rows]
        return lines
    if isinstance(block, Figure):
        if _SCHEME.match(block.src):
            return [_block_md_start(f"{_escape_md(block.alt)} ({_code_md(block.src, False)})")]
        return [f"![{_escape_md(block.alt)}]({_url_md(block.src)})"]
    raise TypeError(f"not a report block: {type(block).__name__}")


def render_markdown(blocks: Sequence[Block]) -> str:
    """The blocks as Markdown, separated by blank lines, ending with one newline."""
    lines: list[str] = []
    for block in blocks:
        lines += [*_block_md(block), ""]
    return "\n".join(lines).rstrip() + "\n"


# ---------------------------------------------------------------------------------- HTML

_STYLE = """
body { font: 15px/1.5 system-ui, -apple-system, "Segoe UI", Roboto, sans-serif;
       color: #1f2328; background: #fff; margin: 0; }
main { max-width: 72rem; margin: 0 auto; padding: 1rem 2rem 4rem; }
h1 { border-bottom: 2px solid #d0d7de; padding-bottom: .3rem; }
h2 { border-bottom: 1px solid #d0d7de; padding-bottom: .2rem; margin-top: 2.5rem; }
code { font-family: ui-monospace, SFMono-Regular, Menlo, Consolas, monospace;
       background: #f3f4f6; padding: .1em .3em; border-radius: 4px; font-size: 90%; }
table { border-collapse: collapse; margin: .5rem 0 1rem; display: block; overflow-x: auto; }
th, td { border: 1px solid #d0d7de; padding: .25rem .6rem; text-align: left;
         vertical-align: top; }
th { background: #f6f8fa; }
tr:nth-child(even) td { background: #fafbfc; }
figure { margin: 1rem 0; }
figure img { max-width: 100%; height: auto; border: 1px solid #d0d7de; }
figcaption { color: #57606a; font-size: 90%; }
ul { padding-left: 1.5rem; }
.clean, tr.clean td { background: #dafbe1 !important; }
.unclean, tr.unclean td { background: #ffebe9 !important; }
.unguaranteed, tr.unguaranteed td { background: #fff8c5 !important; }
p.clean, p.unclean, p.unguaranteed, p.note, ul.holds, ul.partial, ul.fails, ul.unchecked {
  padding: .4rem .7rem; border-left: 4px solid; border-radius: 4px; }
p.clean { border-color: #1a7f37; }
p.unclean { border-color: #cf222e; }
p.unguaranteed { border-color: #bf8700; }
p.note, ul.unchecked { background: #f6f8fa; border-color: #8c959f; }
ul.holds { background: #dafbe1; border-color: #1a7f37; }
ul.partial { background: #fff8c5; border-color: #bf8700; }
ul.fails { background: #ffebe9; border-color: #cf222e; }
ul.holds, ul.partial, ul.fails, ul.unchecked { list-style: none; padding-left: .7rem; }
td.unclean { color: #a40e26; font-weight: 600; }
td.unchecked { color: #57606a; font-style: italic; }
tr.unchecked td { background: #f6f8fa !important; }
td.note { color: #57606a; }
"""

# Nothing but inline styles and data: images may load; no script, no font, no request.
_CSP = "default-src 'none'; img-src data:; style-src 'unsafe-inline'"


def _esc(text: object) -> str:
    return html.escape(str(text), quote=True)


def _class(status: str | None) -> str:
    return f' class="{status}"' if status else ""


def _inline_html(text: Inline) -> str:
    parts = []
    for piece in text:
        if isinstance(piece, Strong):
            parts.append(f"<strong>{_esc(piece.text)}</strong>")
        elif isinstance(piece, Code):
            parts.append(f"<code>{_esc(piece.text)}</code>")
        elif isinstance(piece, Link):
            if _SCHEME.match(piece.href):
                # A URL or an absolute path on another drive: text, never a live reference.
                parts.append(f"{_esc(piece.text)} (<code>{_esc(piece.href)}</code>)")
            else:
                parts.append(f'<a href="{_esc(piece.href)}">{_esc(piece.text)}</a>')
        else:
            parts.append(_esc(piece))
    return "".join(parts)


def _list_html(items: BulletList) -> str:
    out = [f"<ul{_class(items.status)}>"]
    for item in items.items:
        inner = _inline_html(item.text)
        if item.children is not None:
            inner += _list_html(item.children)
        out.append(f"<li{_class(item.status)}>{inner}</li>")
    out.append("</ul>")
    return "".join(out)


def _table_html(table: Table) -> str:
    head = "".join(f"<th>{_inline_html(c)}</th>" for c in table.header)
    rows = []
    for i, row in enumerate(table.rows):
        row_status = table.row_status[i] if table.row_status else None
        cells = []
        for j, cell in enumerate(row):
            status = table.cell_status[i][j] if table.cell_status else None
            cells.append(f"<td{_class(status)}>{_inline_html(cell)}</td>")
        rows.append(f"<tr{_class(row_status)}>{''.join(cells)}</tr>")
    return f"<table><thead><tr>{head}</tr></thead><tbody>{''.join(rows)}</tbody></table>"


def _figure_html(figure: Figure, read: Callable[[str], bytes | None]) -> str:
    data = read(figure.src)
    mime = mimetypes.guess_type(figure.src)[0] or ""
    if data is None or not mime.startswith("image/"):
        return (f'<p class="unclean">Figure <code>{_esc(figure.src)}</code> is missing '
                f"from the results folder.</p>")
    uri = f"data:{mime};base64,{base64.b64encode(data).decode('ascii')}"
    return (f'<figure><img src="{uri}" alt="{_esc(figure.alt)}">'
            f"<figcaption>{_esc(figure.alt)}</figcaption></figure>")


def _block_html(block: Block, read: Callable[[str], bytes | None]) -> str:
    if isinstance(block, Heading):
        return f"<h{block.level}{_class(block.status)}>{_inline_html(block.text)}</h{block.level}>"
    if isinstance(block, Paragraph):
        return f"<p{_class(block.status)}>{_inline_html(block.text)}</p>"
    if isinstance(block, BulletList):
        return _list_html(block)
    if isinstance(block, Table):
        return _table_html(block)
    if isinstance(block, Figure):
        return _figure_html(block, read)
    raise TypeError(f"not a report block: {type(block).__name__}")


def _reader(base: Path) -> Callable[[str], bytes | None]:
    root = base.resolve()

    def read(src: str) -> bytes | None:
        path = (root / src).resolve()
        # Only files inside the results folder are embedded.
        if root not in path.parents or not path.is_file():
            return None
        return path.read_bytes()

    return read


def render_html(blocks: Sequence[Block], title: str, base: str | Path) -> str:
    """The blocks as one self-contained HTML page.

    Parameters
    ----------
    blocks
        The content.
    title
        The page title (escaped).
    base
        The folder that :attr:`Figure.src` paths are relative to; each figure is read
        from there and embedded as a base64 ``data:`` URI (a missing one is reported in
        the page instead).
    """
    read = _reader(Path(base))
    body = "\n".join(_block_html(block, read) for block in blocks)
    return (
        "<!DOCTYPE html>\n"
        '<html lang="en">\n<head>\n<meta charset="utf-8">\n'
        f'<meta http-equiv="Content-Security-Policy" content="{_CSP}">\n'
        '<meta name="viewport" content="width=device-width, initial-scale=1">\n'
        f"<title>{_esc(title)}</title>\n<style>{_STYLE}</style>\n</head>\n"
        f"<body>\n<main>\n{body}\n</main>\n</body>\n</html>\n"
    )
