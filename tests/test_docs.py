"""The documentation site (``mkdocs.yml``, ``docs/``): complete docstrings, runnable guide.

* every public name of the documented packages (their ``__all__``) and every public
  method / property of a public class has a non-empty docstring of its own (a dataclass's
  generated ``Name(field, ...)`` signature does not count); a public constant has an
  attribute docstring (a string literal right after its assignment, what mkdocstrings
  shows) or a ``#:`` comment right above it; this covers every module with an API page;
* every fenced code block of the pages is tagged with a language, and every ``python``
  block runs: a page's blocks are executed in order in one fresh namespace, in a
  temporary working directory, with the headless matplotlib backend; blocks that are not
  meant to run are tagged ``text``, ``bash``, ``yaml`` or ``json``;
* the navigation names only pages that exist, and every page is in it;
* ``mkdocs build --strict`` succeeds when mkdocs is installed (``make docs`` installs it;
  ``make test`` does not need it).
"""

from __future__ import annotations

import ast
import contextlib
import dataclasses
import importlib
import importlib.util
import inspect
import io
import os
import re
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
MKDOCS_YML = ROOT / "mkdocs.yml"

DOCUMENTED_PACKAGES = (
    "ampc.sets",
    "ampc.invariance",
    "ampc.lmi",
    "ampc.models",
    "ampc.estimation",
    "ampc.control",
    "ampc.control.ocp",
    "ampc.sim",
    "ampc.experiments",
)

#: Every module with a page in the API reference (``::: module`` in docs/api/*.md).
API_MODULES = tuple(sorted({m for page in sorted((DOCS / "api").glob("*.md"))
                            for m in re.findall(r"^::: ([\w.]+)\s*$",
                                                page.read_text(encoding="utf-8"), flags=re.M)}))

#: Languages of code blocks that are shown, not run.
NOT_RUN = {"text", "bash", "yaml", "json", "toml"}

FENCE = re.compile(
    r"^(?P<indent>[ \t]*)```(?P<lang>[^\s`]*)[^\n]*\n(?P<body>.*?)^(?P=indent)```[ \t]*$",
    re.M | re.S,
)


# ------------------------------------------------------------------ docstrings


def _own_class_doc(cls: type) -> str:
    doc = cls.__dict__.get("__doc__") or ""
    if dataclasses.is_dataclass(cls) and doc.startswith(cls.__name__ + "("):
        return ""  # the signature dataclasses generate when there is no docstring
    return doc.strip()


def _member_doc(cls: type, name: str) -> str | None:
    """Docstring of a public method/property of ``cls`` defined in ampc (None: not one)."""
    try:
        static = inspect.getattr_static(cls, name)
    except AttributeError:
        return None
    if isinstance(static, (staticmethod, classmethod)):
        fn = static.__func__
    elif isinstance(static, property):
        fn = static.fget
    elif inspect.isfunction(static):
        fn = static
    else:
        cached = getattr(static, "func", None)  # functools.cached_property
        if cached is None or not inspect.isfunction(cached):
            return None
        fn = cached
    if not getattr(fn, "__module__", "").startswith("ampc"):
        return None
    doc = static.__doc__ if isinstance(static, property) else inspect.getdoc(getattr(cls, name))
    return (doc or "").strip()


def _constant_has_docstring(package: str, name: str) -> bool:
    """Whether a module of ``package`` documents its assignment of ``name``.

    Documented means an attribute docstring (a string literal right after the
    assignment, which mkdocstrings shows) or a ``#:`` comment right above it (the
    convention of some modules of the code base).
    """
    module = importlib.import_module(package)
    files = [Path(module.__file__)]
    if Path(module.__file__).name == "__init__.py":
        files += sorted(Path(module.__file__).parent.glob("*.py"))
    for path in files:
        source = path.read_text(encoding="utf-8")
        lines = source.splitlines()
        body = ast.parse(source).body
        for stmt, nxt in zip(body, [*body[1:], None], strict=True):
            targets = (stmt.targets if isinstance(stmt, ast.Assign)
                       else [stmt.target] if isinstance(stmt, ast.AnnAssign) else [])
            if any(isinstance(t, ast.Name) and t.id == name for t in targets):
                literal = (isinstance(nxt, ast.Expr) and isinstance(nxt.value, ast.Constant)
                           and isinstance(nxt.value.value, str) and bool(nxt.value.value.strip()))
                above = lines[stmt.lineno - 2].strip() if stmt.lineno >= 2 else ""
                return literal or (above.startswith("#:") and len(above) > 2)
    return False


def missing_docstrings(package: str) -> list[str]:
    """Public names of ``package`` (and members of its public classes) without a docstring."""
    module = importlib.import_module(package)
    missing = []
    if not (module.__doc__ or "").strip():
        missing.append(package)
    for name in module.__all__:
        obj = getattr(module, name)
        where = f"{package}.{name}"
        if inspect.ismodule(obj):
            if not (obj.__doc__ or "").strip():
                missing.append(where)
        elif inspect.isclass(obj):
            if not _own_class_doc(obj):
                missing.append(where)
            for attr in dir(obj):
                if not attr.startswith("_") and _member_doc(obj, attr) == "":
                    missing.append(f"{where}.{attr}")
        elif callable(obj):
            if not (obj.__doc__ or "").strip():
                missing.append(where)
        elif not _constant_has_docstring(package, name):
            missing.append(f"{where} (constant)")
    return missing


@pytest.mark.parametrize("package", sorted(set(DOCUMENTED_PACKAGES) | set(API_MODULES)))
def test_every_public_name_has_a_docstring(package: str) -> None:
    assert hasattr(importlib.import_module(package), "__all__"), "declare the public names"
    assert missing_docstrings(package) == []


def test_the_docstring_check_sees_a_missing_docstring() -> None:
    @dataclasses.dataclass(frozen=True)
    class NoDoc:
        x: int = 0

        def method(self) -> int:
            return self.x

        @property
        def prop(self) -> int:
            return self.x

    NoDoc.method.__module__ = NoDoc.prop.fget.__module__ = "ampc.fake"
    assert _own_class_doc(NoDoc) == ""
    assert _member_doc(NoDoc, "method") == "" and _member_doc(NoDoc, "prop") == ""
    assert _constant_has_docstring("ampc.sets", "TOL")  # a string literal after it
    assert _constant_has_docstring("ampc.experiments.report", "LARGE_DIFFERENCE")  # "#:" above
    assert not _constant_has_docstring("ampc.sets", "NOT_A_NAME")


# ------------------------------------------------------------------ pages


def nav_pages() -> list[str]:
    """The pages named in the ``nav`` of mkdocs.yml (paths relative to docs/)."""
    text = MKDOCS_YML.read_text(encoding="utf-8")
    nav = text[text.index("\nnav:"):]
    return re.findall(r":\s*([\w./-]+\.md)\s*$", nav, flags=re.M)


def guide_pages() -> list[Path]:
    """Every Markdown page of the site except the generated API reference."""
    return sorted(p for p in DOCS.rglob("*.md") if "api" not in p.relative_to(DOCS).parts)


def code_blocks(text: str) -> list[tuple[str, str]]:
    """``(language, body)`` of every fenced block, in order."""
    return [(m["lang"], textwrap.dedent(m["body"])) for m in FENCE.finditer(text)]


def test_the_navigation_and_the_pages_agree() -> None:
    named = nav_pages()
    assert len(named) == len(set(named)), "a page is listed twice in the nav"
    assert [p for p in named if not (DOCS / p).is_file()] == []
    present = {p.relative_to(DOCS).as_posix() for p in DOCS.rglob("*.md")}
    assert sorted(present - set(named)) == []


def test_the_required_pages_exist() -> None:
    named = set(nav_pages())
    for page in ("getting-started.md", "reproduction.md", "architecture.md", "config.md",
                 "guide/sets.md", "guide/estimators.md", "guide/experiments.md",
                 "guide/campaigns.md", "controllers/index.md"):
        assert page in named, page
    api = " ".join((DOCS / p).read_text(encoding="utf-8") for p in named if p.startswith("api/"))
    for package in DOCUMENTED_PACKAGES:
        assert f"::: {package}\n" in api, package


@pytest.mark.parametrize("page", guide_pages(), ids=lambda p: p.relative_to(DOCS).as_posix())
def test_every_code_block_is_tagged(page: Path) -> None:
    text = page.read_text(encoding="utf-8")
    blocks = code_blocks(text)
    assert text.count("```") == 2 * len(blocks), "unbalanced or unparsed code fences"
    untagged = [body.splitlines()[0] if body else "" for lang, body in blocks if not lang]
    assert untagged == [], "tag every block (python runs; text/bash/yaml/json are shown)"
    unknown = {lang for lang, _ in blocks} - NOT_RUN - {"python"}
    assert unknown == set()


def table_shapes(text: str) -> list[list[int]]:
    """Cell counts of the rows of every Markdown table outside code blocks."""
    text = FENCE.sub("", text)
    tables, rows = [], []
    for line in [*text.splitlines(), ""]:
        if line.startswith("|"):
            rows.append(len(re.findall(r"(?<!\\)\|", line.strip())) - 1)
        elif rows:
            tables.append(rows)
            rows = []
    return tables


@pytest.mark.parametrize("page", guide_pages(), ids=lambda p: p.relative_to(DOCS).as_posix())
def test_every_table_row_has_as_many_cells_as_its_header(page: Path) -> None:
    # an unescaped | inside \( ... \) would split a cell: write \lvert, \rvert, \mid, \|
    for rows in table_shapes(page.read_text(encoding="utf-8")):
        assert len(set(rows)) == 1, rows


def test_the_table_check_sees_a_split_cell() -> None:
    assert table_shapes("| a | b |\n|---|---|\n| \\(|x|\\) | 2 |\n") == [[2, 2, 4]]
    assert table_shapes("| a | b |\n|---|---|\n| \\(\\|x\\|\\) | 2 |\n") == [[2, 2, 2]]


RUNNABLE = [p for p in guide_pages()
            if any(lang == "python" for lang, _ in code_blocks(p.read_text(encoding="utf-8")))]


def run_python_blocks(text: str, where: str, out: io.StringIO | None = None) -> dict:
    """Execute the ``python`` blocks of a page in order in one fresh namespace."""
    namespace: dict = {"__name__": "__main__"}
    out = io.StringIO() if out is None else out
    for i, (lang, body) in enumerate(code_blocks(text)):
        if lang == "python":
            with contextlib.redirect_stdout(out):
                exec(compile(body, f"{where} [block {i}]", "exec"), namespace)
    return namespace


@pytest.mark.parametrize("page", RUNNABLE, ids=lambda p: p.relative_to(DOCS).as_posix())
def test_every_python_block_of_a_page_runs(page: Path, tmp_path, monkeypatch) -> None:
    import matplotlib

    matplotlib.use("Agg")
    monkeypatch.setenv("MPLBACKEND", "Agg")
    monkeypatch.chdir(tmp_path)
    run_python_blocks(page.read_text(encoding="utf-8"), str(page.relative_to(ROOT)))
    import matplotlib.pyplot as plt

    plt.close("all")


def test_the_block_runner_runs_blocks_in_order_and_fails_on_a_broken_one() -> None:
    page = "```python\nx = 1\n```\n\n```text\nnot python\n```\n\n```python\ny = x + 1\n```\n"
    assert run_python_blocks(page, "page")["y"] == 2
    with pytest.raises(NameError):
        run_python_blocks("```python\nz = undefined_name\n```\n", "page")
    assert code_blocks("```\nuntagged\n```\n") == [("", "untagged\n")]


def test_the_getting_started_loop_is_short_and_its_audit_clean(tmp_path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    page = (DOCS / "getting-started.md").read_text(encoding="utf-8")
    first = next(body for lang, body in code_blocks(page) if lang == "python")
    assert len([line for line in first.splitlines() if line.strip()]) <= 22
    out = io.StringIO()
    namespace = run_python_blocks(f"```python\n{first}```\n", "getting-started.md", out)
    assert namespace["run"].audit.clean
    printed = out.getvalue().splitlines()[0]
    assert f"```text\n{printed}\n```" in page  # the page shows what the loop prints


# ------------------------------------------------------------------ the reproduction notes

REPRODUCTION = DOCS / "reproduction.md"
HEADING = re.compile(r"^(#{1,6}) (.+?)\s*$", re.M)


def markdown_slug(heading: str) -> str:
    """The anchor MkDocs (Python-Markdown's ``toc``) gives a heading."""
    import unicodedata

    text = unicodedata.normalize("NFKD", heading).encode("ascii", "ignore").decode("ascii")
    text = re.sub(r"[^\w\s-]", "", text).strip().lower()
    return re.sub(r"[-\s]+", "-", text)


def reproduction_anchors() -> set[str]:
    """Anchors of the headings of docs/reproduction.md that MkDocs and GitHub agree on.

    A heading that occurs more than once gets a numbered anchor, differently numbered by
    the two, so only headings that occur once count."""
    from ampc.experiments.report import _slug

    headings = [m[2] for m in HEADING.finditer(FENCE.sub("", REPRODUCTION.read_text("utf-8")))]
    unique = [h for h in headings if headings.count(h) == 1]
    return {markdown_slug(h) for h in unique} & {_slug(h) for h in unique}


def test_every_study_links_to_a_heading_of_the_reproduction_notes() -> None:
    """The report links each study to its section (``reproduction_section``): the heading
    exists once, and both MkDocs and GitHub give it the anchor the report writes."""
    from ampc.experiments import get, names
    from ampc.experiments.registry import load_all
    from ampc.experiments.report import _slug

    load_all()
    text = FENCE.sub("", REPRODUCTION.read_text(encoding="utf-8"))
    headings = [m[2] for m in HEADING.finditer(text)]
    sections = {n: get(n).reproduction_section for n in names()}
    assert any(sections.values())
    for name, section in sections.items():
        if section:
            assert headings.count(section) == 1, (name, section)
            assert _slug(section) in reproduction_anchors(), (name, section)


def test_every_link_into_the_reproduction_notes_names_a_heading() -> None:
    pages = [*guide_pages(), ROOT / "README.md"]
    links = [(p.name, a) for p in pages
             for a in re.findall(r"reproduction\.md#([\w-]+)", p.read_text(encoding="utf-8"))]
    assert links
    anchors = reproduction_anchors()
    assert [link for link in links if link[1] not in anchors] == []


def test_no_text_is_about_how_or_when_the_work_was_done() -> None:
    """Docs, sources, tests, examples and benchmarks state what is true now: no numbered
    work periods and no tracker references (git keeps the history)."""
    words = ("sess" + "ions?", "iss" + "ues?", "PR")
    history = re.compile(r"\b(?:" + "|".join(words) + r") #?\d|\(#\d+\)", re.I)
    roots = [ROOT / d for d in ("docs", "src", "tests", "examples", "benchmarks")]
    files = [ROOT / "README.md", *(p for r in roots for p in sorted(r.rglob("*"))
                                   if p.suffix in {".py", ".md", ".yml", ".yaml", ".toml"})]
    hits = [f"{p.relative_to(ROOT)}:{n}: {line.strip()}"
            for p in files for n, line in enumerate(p.read_text("utf-8").splitlines(), 1)
            if history.search(line)]
    assert hits == []
    assert history.search("measured in s" + "ession 3") and history.search("see (" + "#12)")


# ------------------------------------------------------------------ the build


def test_mkdocs_build_strict(tmp_path) -> None:
    pytest.importorskip("mkdocs", reason="mkdocs is not installed (make docs installs it)")
    pytest.importorskip("material", reason="mkdocs-material is not installed (make docs)")
    pytest.importorskip("mkdocstrings", reason="mkdocstrings is not installed (make docs)")
    pytest.importorskip("latex2mathml", reason="latex2mathml is not installed (make docs)")
    exe = shutil.which("mkdocs", path=str(Path(sys.executable).parent)) or shutil.which("mkdocs")
    cmd = ([exe] if exe else [sys.executable, "-m", "mkdocs"]) + [
        "build", "--strict", "-f", str(MKDOCS_YML), "--site-dir", str(tmp_path / "site")]
    env = dict(os.environ, NO_MKDOCS_2_WARNING="1",
               PYTHONPATH=os.pathsep.join([str(ROOT / "src"), os.environ.get("PYTHONPATH", "")]))
    proc = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert (tmp_path / "site" / "index.html").is_file()
    page = (tmp_path / "site" / "controllers" / "tube" / "index.html").read_text(encoding="utf-8")
    assert "<math" in page and 'class="arithmatex">\\(' not in page  # rendered at build time


def test_the_role_hook_shows_sphinx_roles_as_code() -> None:
    spec = importlib.util.spec_from_file_location("rst_roles", DOCS / "hooks" / "rst_roles.py")
    hook = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(hook)
    html = ("a :class:<code>~ampc.sets.Polytope</code>, :func:<code>simulate</code> and "
            "<code>x</code>")
    assert hook.on_page_content(html) == (
        "a <code>Polytope</code>, <code>simulate</code> and <code>x</code>")
    assert "hooks/rst_roles.py" in MKDOCS_YML.read_text(encoding="utf-8")


def test_the_math_hook_renders_tex_as_mathml() -> None:
    """Formulas become MathML at build time (bold as Unicode bold, ``aligned`` as a table);
    a formula the converter does not know fails with the formula named."""
    pytest.importorskip("latex2mathml", reason="latex2mathml is not installed (make docs)")
    pytest.importorskip("mkdocs", reason="mkdocs is not installed (make docs installs it)")
    spec = importlib.util.spec_from_file_location("math_mathml", DOCS / "hooks" / "math_mathml.py")
    hook = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(hook)
    out = hook.on_page_content('a <span class="arithmatex">\\(x \\le \\mathbf{1}\\)</span> b '
                               '<div class="arithmatex">\\[\\begin{aligned} & a &&(1)\\\\ '
                               '& b &&(2)\\end{aligned}\\]</div>')
    assert out.count("<math") == 2 and 'display="block"' in out and "<mtable" in out
    assert "\\(" not in out and "\\mathbf" not in out and "\U0001D7CF" in out
    from mkdocs.exceptions import PluginError
    with pytest.raises(PluginError, match="foo"):
        hook.on_page_content('<span class="arithmatex">\\(\\foo x\\)</span>')
    assert "hooks/math_mathml.py" in MKDOCS_YML.read_text(encoding="utf-8")
