"""The self-contained ``report.html``: same content as report.md, embedded figures, no
network references, the audit coloured, all text escaped."""

from __future__ import annotations

import base64
import html
import importlib
import re
import sys
from html.parser import HTMLParser
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ampc.experiments.document import (
    BulletList,
    Figure,
    Link,
    ListItem,
    Paragraph,
    Table,
    render_html,
    render_markdown,
)
from ampc.experiments.registry import RunSpec
from ampc.experiments.report import REPORT_HTML_FILE, report_blocks, write_report
from ampc.experiments.results import load_summary, write_run

_HERE = Path(__file__).resolve().parent
if str(_HERE) not in sys.path:
    sys.path.insert(0, str(_HERE))
toy = importlib.import_module("ampc_toy_experiments")

HOSTILE = '<script>alert("x")</script> & <img src=x onerror=alert(1)>'


class _Elements(HTMLParser):
    """Every start tag with its attributes, and the text outside tags."""

    def __init__(self) -> None:
        super().__init__(convert_charrefs=True)
        self.tags: list[tuple[str, dict[str, str | None]]] = []
        self.text: list[str] = []

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        self.tags.append((tag, dict(attrs)))

    def handle_data(self, data: str) -> None:
        self.text.append(data)


def _parse(text: str) -> _Elements:
    parser = _Elements()
    parser.feed(text)
    parser.close()
    return parser


def _summary(name: str, audit: dict, figures: list[str] | None = None) -> dict:
    return {"experiment": name, "quick": False, "seed": 0, "thesis": {},
            "metrics": {"C": {"J": 1.0}}, "audit": audit, "timing": {},
            "figures": figures or []}


def _toy_folder(tmp_path: Path) -> list[dict]:
    summaries = []
    for experiment, seed in ((toy.TOY_OK, 3), (toy.TOY_AUDIT, 1)):
        spec = RunSpec(seed=seed, quick=True)
        summaries.append(load_summary(write_run(experiment, spec, experiment.run(spec),
                                                tmp_path)))
    return summaries


def test_report_html_is_written_beside_report_md_with_every_figure_embedded(
    tmp_path: Path,
) -> None:
    summaries = _toy_folder(tmp_path)
    md = write_report(tmp_path, summaries)
    page = tmp_path / REPORT_HTML_FILE
    assert md.is_file() and page.is_file()
    text = page.read_text(encoding="utf-8")
    images = [attrs for tag, attrs in _parse(text).tags if tag == "img"]
    figures = [f"{s['experiment']}/{f}" for s in summaries for f in s["figures"]]
    assert len(figures) == 2 and len(images) == len(figures)
    for figure, attrs in zip(figures, images, strict=True):
        src = attrs["src"] or ""
        assert src.startswith("data:image/png;base64,")
        # The embedded bytes are the figure file itself.
        assert base64.b64decode(src.split(",", 1)[1]) == (tmp_path / figure).read_bytes()
    # No temporary files of the atomic writes are left behind.
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]


def test_report_html_references_no_network_resource(tmp_path: Path) -> None:
    write_report(tmp_path, _toy_folder(tmp_path))
    text = (tmp_path / REPORT_HTML_FILE).read_text(encoding="utf-8")
    tags = _parse(text).tags
    for tag, attrs in tags:
        for key in ("src", "href"):
            value = attrs.get(key)
            if value is not None:
                assert not re.match(r"(?i)\s*(https?:)?//", value), (tag, key, value)
    assert not [t for t, _ in tags if t in ("script", "link", "iframe", "object")]
    assert "@import" not in text and "url(" not in text
    assert "Content-Security-Policy" in text and "default-src 'none'" in text
    # A link target with a scheme is shown as text, never as a live reference.
    page = render_html([Paragraph((Link("why", "https://example.org/x"),))], "t", tmp_path)
    assert not [a for t, a in _parse(page).tags if t == "a"]
    assert "https://example.org/x" in page


def test_report_html_marks_clean_unclean_and_unguaranteed_audits(tmp_path: Path) -> None:
    summaries = [
        _summary("clean-one", {"C": {"constraint_violations": 0, "solver_failures": 0}}),
        _summary("unclean-one", {"C": {"constraint_violations": 3, "solver_failures": 0}}),
        _summary("amber-one", {"C": {"constraint_violations": 2, "assumptions_hold": 0}}),
    ]
    write_report(tmp_path, summaries)
    text = (tmp_path / REPORT_HTML_FILE).read_text(encoding="utf-8")
    sections = {s["experiment"]: text[text.index(f"<h2>{s['experiment']}</h2>"):]
                for s in summaries}
    clean = sections["clean-one"][: sections["clean-one"].index("<h2>", 4)]
    unclean = sections["unclean-one"][: sections["unclean-one"].index("<h2>", 4)]
    amber = sections["amber-one"]
    assert '<p class="clean"><strong>Guarantee audit clean</strong>' in clean
    assert '<tr class="clean"><td>C</td>' in clean and "unclean" not in clean
    assert '<p class="unclean"><strong>Guarantee audit not clean:</strong> C: 3 constraint' \
        in unclean
    assert '<tr class="unclean"><td>C</td><td class="unclean">3</td>' in unclean
    assert '<p class="unguaranteed">Without a guarantee' in amber
    assert '<tr class="unguaranteed"><td>C</td>' in amber
    # The style sheet gives each of the three its colour.
    for status, colour in (("clean", "#dafbe1"), ("unclean", "#ffebe9"),
                           ("unguaranteed", "#fff8c5")):
        assert re.search(rf"\.{status}, tr\.{status} td \{{ background: {colour}", text)
    # The not-checked counts are shown as such; an audit with nothing checked is grey.
    assert '<td class="unchecked">not checked</td>' in clean
    write_report(tmp_path, [_summary("blind", {"C": {"constraint_violations": None}})])
    blind = (tmp_path / REPORT_HTML_FILE).read_text(encoding="utf-8")
    assert '<tr class="unchecked"><td>C</td>' in blind and "Guarantee audit clean" not in blind


def test_report_html_shows_the_claims_and_verdicts(tmp_path: Path) -> None:
    from ampc.experiments import ch6_agv

    summary = {
        "experiment": "ch6-agv", "quick": False, "seed": 0, "thesis": ch6_agv.THESIS,
        "metrics": {"ALMPC": {"J_p": 0.0839, "MSE_x": 0.0045},
                    "RMPC": {"J_p": 0.1496, "MSE_x": 0.0044}},
        "audit": {}, "timing": {}, "figures": [],
    }
    write_report(tmp_path, [summary])
    text = (tmp_path / REPORT_HTML_FILE).read_text(encoding="utf-8")
    assert ('<ul class="holds"><li><strong>Thesis (Table 6.1):</strong> ALMPC 32 % less '
            "J_p than RMPC.</li>") in text
    assert "<li><strong>Verdict:</strong> holds (our advantage" in text
    assert '<ul class="fails">' in text  # MSE_x: ours is not lower
    assert "<strong>Verdict:</strong> not reproduced" in text


def test_report_html_escapes_every_text(tmp_path: Path) -> None:
    summary = _summary(
        "hostile", {HOSTILE: {"constraint_violations": 0}}, figures=[])
    summary["metrics"] = {HOSTILE: {HOSTILE: 1.0}}
    write_report(tmp_path, [summary], failures={HOSTILE: HOSTILE})
    text = (tmp_path / REPORT_HTML_FILE).read_text(encoding="utf-8")
    parsed = _parse(text)
    assert "<script" not in text and "onerror=" not in text.replace("onerror=alert", "")
    assert not [t for t, _ in parsed.tags if t in ("script",)]
    assert not [a for t, a in parsed.tags if "onerror" in a]
    assert html.escape(HOSTILE, quote=True) in text
    # The text a reader sees is the hostile string itself, verbatim.
    assert "".join(parsed.text).count(HOSTILE) >= 4
    # An alt text and a link target are attribute values: escaped too.
    page = render_html([Figure('a" onload="x', "f.png"), Paragraph((Link("l", '"><b>'),))],
                       "t", tmp_path)
    assert [a for t, a in _parse(page).tags if t == "a"] == [{"href": '"><b>'}]
    assert "onload=" not in page.replace("onload=&quot;", "")


def test_a_missing_figure_is_reported_in_the_page_not_linked(tmp_path: Path) -> None:
    base = tmp_path / "results"
    base.mkdir()
    (tmp_path / "outside.png").write_bytes(b"\x89PNG")
    page = render_html([Figure("gone", "exp/gone.png"), Figure("out", "../outside.png")],
                       "t", base)
    assert not [t for t, _ in _parse(page).tags if t == "img"]
    assert "<code>exp/gone.png</code> is missing" in page
    assert "<code>../outside.png</code> is missing" in page  # nothing outside the folder


def test_markdown_and_html_come_from_the_same_blocks(tmp_path: Path) -> None:
    summaries = _toy_folder(tmp_path)
    blocks = report_blocks(tmp_path, summaries)
    md = render_markdown(blocks)
    assert "## toy-ok" in md and "| P | J | 1 |" in md
    page = render_html(blocks, "t", tmp_path)
    parsed = "".join(_parse(page).text)
    for cell in ("toy-ok", "toy-audit", "Guarantee audit not clean:", "P: 2 constraint "
                 "violations; P: 1 solver failures.", "Time per solve (ms):"):
        assert cell in md and cell in parsed


def test_document_blocks_validate_their_shape() -> None:
    with pytest.raises(ValueError, match="row 0 has 1 cells"):
        Table((("a",), ("b",)), ((("x",),),))
    with pytest.raises(ValueError, match="status must be one of"):
        Paragraph(("x",), status="purple")
    nested = BulletList((ListItem(("a:",), BulletList((ListItem(("b",)),))),))
    assert render_markdown([nested]) == "- a:\n  - b\n"


def test_ampc_reproduce_writes_report_html_beside_report_md(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    from ampc import cli
    from ampc.experiments import registry

    monkeypatch.setattr(registry, "names", lambda: ["toy-ok"])
    assert cli.main(["reproduce", "--quick", "--out", str(tmp_path)]) == 0
    assert "report.html" in capsys.readouterr().out
    text = (tmp_path / REPORT_HTML_FILE).read_text(encoding="utf-8")
    assert "<h2>toy-ok</h2>" in text and "data:image/png;base64," in text


# ------------------------------------------------------------------- report.md escaping

_MD_HOSTILE = (
    "R | 9 | 9 | 9 | 9 | 9",
    "<img src=x onerror=alert(1)>",
    "[x](javascript:alert(1))",
    "![i](javascript:alert(1))",
    "<javascript:alert(1)>",
    "&lt;b&gt; &#60;script&#62; &amp;",
    "`code` ``two`` **bold** _it_ ~~del~~ \\| \\",
    "- item\n# heading\n---\n| a | b |\n|---|---|",
    "    indented 1. x 2) y",
    "$\\frac{1}{$",
)
_MD_ALPHABET = st.sampled_from(list("|[]()<>`*_~#!&\\-+=.:;$ \n") + list("abcJp019<>"))
_LABEL = st.one_of(st.sampled_from(_MD_HOSTILE), st.text(_MD_ALPHABET, min_size=1, max_size=40),
                   st.lists(st.sampled_from(_MD_HOSTILE), min_size=1, max_size=3).map("".join))


def _markdown_tokens(text: str) -> list:
    markdown_it = pytest.importorskip("markdown_it", reason="markdown-it-py (extra 'dev')")
    # CommonMark with GFM tables and raw HTML recognised (so that any HTML would show)
    return markdown_it.MarkdownIt("commonmark", {"html": True}).enable("table").parse(text)


def _text_of(inline) -> str:
    return "".join(t.content for t in inline.children or () if t.type in ("text", "code_inline"))


@settings(max_examples=60, deadline=None)
@given(label=_LABEL, message=_LABEL)
def test_report_md_renders_user_text_as_text(tmp_path_factory, label: str, message: str):
    """A controller label, metric name and error message of any text cannot change a
    table's column count, inject an HTML tag or make a link: report.md shows it as text
    (its line breaks as spaces)."""
    from ampc.experiments.results import AUDIT_KEYS

    tmp_path = tmp_path_factory.mktemp("md")
    summary = _summary("fuzz", {label: {"constraint_violations": 0, "solver_failures": 1}})
    summary["metrics"] = {label: {label: 1.0}}
    summary["timing"] = {label: {"median_ms": 1.0, "p95_ms": 2.0, "max_ms": 3.0}}
    text = write_report(tmp_path, [summary], failures={label: message}).read_text("utf-8")
    tokens = _markdown_tokens(text)
    assert not [t for t in tokens if t.type == "html_block"]
    inlines = [t for t in tokens if t.type == "inline"]
    children = [c for t in inlines for c in t.children or ()]
    assert not [c for c in children if c.type in ("html_inline", "image")]
    hrefs = [c.attrs.get("href", "") for c in children if c.type == "link_open"]
    assert all("reproduction.md" in h and ":" not in h for h in hrefs), hrefs
    # every row of a table has its header's column count: experiments (3), thesis vs
    # ours (5), audit (1 + AUDIT_KEYS), timing (4)
    tables: list[list[int]] = []
    for t in tokens:
        if t.type == "table_open":
            tables.append([])
        elif t.type == "tr_open":
            tables[-1].append(0)
        elif t.type in ("th_open", "td_open"):
            tables[-1][-1] += 1
    assert [sorted(set(rows)) for rows in tables] == [[3], [5], [1 + len(AUDIT_KEYS)], [4]]
    assert [len(rows) for rows in tables] == [2, 2, 2, 2]  # header and the one row
    shown = re.sub(r"[\r\n]+", " ", label).strip()
    cells = [_text_of(t) for t in inlines]
    # the label is shown verbatim: the controller and metric cells, audit, timing
    assert cells.count(shown) >= 4 if shown else True
    # no heading or list item other than the report's own
    assert sum(t.type == "heading_open" for t in tokens) == 3  # title, failures, fuzz


def test_report_md_tables_keep_their_columns_for_a_forged_label(tmp_path: Path) -> None:
    """A label forging five audit columns stays one cell: the real counts stay in
    their columns."""
    from ampc.experiments.results import AUDIT_KEYS

    label = "R | 9 | 9 | 9 | 9 | 9"
    summary = _summary("forged", {label: {"constraint_violations": 0, "solver_failures": 0}})
    text = write_report(tmp_path, [summary]).read_text("utf-8")
    tokens = _markdown_tokens(text)
    rows, cells = [], []
    for t in tokens:
        if t.type == "tr_open":
            cells = []
        elif t.type == "inline":
            cells.append(_text_of(t))
        elif t.type == "tr_close":
            rows.append(cells)
    audit_rows = [r for r in rows if len(r) == 1 + len(AUDIT_KEYS)]
    assert [r[:3] for r in audit_rows[1:]] == [[label, "0", "0"]]  # after the header


def test_report_html_inlines_the_reproduction_notes_it_refers_to(tmp_path: Path) -> None:
    summary = {**_summary("ch6-agv", {"C": {"constraint_violations": 0}}),
               "thesis": {"C": {"J": 2.0}}}
    write_report(tmp_path, [summary])
    text = (tmp_path / REPORT_HTML_FILE).read_text(encoding="utf-8")
    hrefs = [a.get("href") or "" for tag, a in _parse(text).tags if tag == "a"]
    assert not any("reproduction.md" in h for h in hrefs)
    assert "section “Chapter 6 (Section 6.5, experiment `ch6-agv`)” (at the end of this page)" \
        in html.unescape(text)
    assert "<h2>Reproduction notes</h2>" in text
    notes = (Path(__file__).resolve().parents[2] / "docs" / "reproduction.md").read_text()
    chapter = notes[notes.index("## Chapter 6 (Section 6.5"):]
    heading = next(line for line in chapter.splitlines() if line.startswith("### "))
    assert html.escape(heading[4:], quote=False) in text
    # report.md keeps its relative link (the folder beside the source tree)
    assert "reproduction.md#chapter-6" in (tmp_path / "report.md").read_text()
