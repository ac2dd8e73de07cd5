"""MkDocs hook: render the pages' TeX as MathML at build time (no JavaScript, no network).

``pymdownx.arithmatex`` (``generic: true``) leaves ``\\(...\\)`` in ``<span
class="arithmatex">`` and ``\\[...\\]`` in ``<div class="arithmatex">``. This hook converts
each to MathML with ``latex2mathml`` (pure Python, the ``docs`` extra), which every
current browser renders natively, so the site shows its equations offline. A formula
that does not convert fails the build with the page and the TeX named.
"""

from __future__ import annotations

import html as html_lib
import re
from typing import Any

from latex2mathml.converter import convert
from mkdocs.exceptions import PluginError

MATH = re.compile(r'<(span|div) class="arithmatex">(.*?)</\1>', re.S)
#: latex2mathml passes an unknown command through as text, e.g. ``<mi>\foo</mi>``.
UNKNOWN = re.compile(r">(\\[A-Za-z]+)")

#: Environments latex2mathml does not know, and the equivalent it does.
ENVIRONMENTS = {"aligned": "align*"}

#: ``mathvariant="bold"`` (from ``\mathbf``), which MathML Core browsers ignore.
BOLD = re.compile(r'<(m[in]) mathvariant="bold">([A-Za-z0-9]+)</\1>')


def _bold(match: re.Match[str]) -> str:
    """The same token in the Unicode mathematical bold letters and digits."""
    def one(c: str) -> str:
        if c.isdigit():
            return chr(0x1D7CE + int(c))
        return chr((0x1D400 if c.isupper() else 0x1D41A) + ord(c.lower()) - ord("a"))
    return f"<{match.group(1)}>{''.join(one(c) for c in match.group(2))}</{match.group(1)}>"


def to_mathml(tex: str, display: bool) -> str:
    """MathML of one formula (``tex`` without its delimiters)."""
    for env, known in ENVIRONMENTS.items():
        tex = tex.replace(f"\\begin{{{env}}}", f"\\begin{{{known}}}")
        tex = tex.replace(f"\\end{{{env}}}", f"\\end{{{known}}}")
    out = convert(tex, display="block" if display else "inline")
    out = BOLD.sub(_bold, out)
    unknown = UNKNOWN.search(out)
    if unknown or "<merror" in out or "<mi>&</mi>" in out:
        raise ValueError(f"not converted: {unknown.group(1) if unknown else 'an alignment &'}")
    return out


def _replace(match: re.Match[str], page: Any) -> str:
    tag, body = match.group(1), html_lib.unescape(match.group(2)).strip()
    if body[:2] in ("\\(", "\\[") and body[-2:] in ("\\)", "\\]"):
        body = body[2:-2]
    try:
        mathml = to_mathml(body, display=tag == "div")
    except Exception as exc:  # latex2mathml raises many types; name the formula
        where = getattr(getattr(page, "file", None), "src_uri", "?")
        raise PluginError(f"{where}: cannot render the formula {body!r} ({exc})") from exc
    return f'<{tag} class="arithmatex">{mathml}</{tag}>'


def on_page_content(html: str, page: Any = None, **kwargs: object) -> str:
    """MkDocs ``on_page_content`` event: replace every arithmatex formula by MathML."""
    return MATH.sub(lambda m: _replace(m, page), html)
