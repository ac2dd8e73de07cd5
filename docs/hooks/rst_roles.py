"""MkDocs hook: show the reStructuredText roles of ampc's docstrings as plain code.

The docstrings use Sphinx roles (``:class:`~ampc.sets.Polytope```, ``:func:`simulate```),
which mkdocstrings renders literally as ``:class:<code>~ampc.sets.Polytope</code>``. This
hook drops the role and, for a ``~``-prefixed target, keeps its last component, as Sphinx
would: ``<code>Polytope</code>``.
"""

from __future__ import annotations

import re

ROLE = re.compile(
    r":(?:py:)?(?:class|func|meth|mod|data|attr|exc|obj|const|term|ref):<code>(~?)([^<]*)</code>"
)


def strip_role(match: re.Match[str]) -> str:
    """``<code>target</code>``; the last component of a ``~``-prefixed target."""
    tilde, target = match.group(1), match.group(2)
    return f"<code>{target.rsplit('.', 1)[-1] if tilde else target}</code>"


def on_page_content(html: str, **kwargs: object) -> str:
    """MkDocs ``on_page_content`` event: rewrite the roles of a rendered page."""
    return ROLE.sub(strip_role, html)
