"""The layers of docs/architecture.md hold: a module imports only its own layer or lower.

errors, _validation  <  sets  <  invariance, lmi  <  models  <  estimation  <  control
<  sim  <  plots  <  experiments  <  cli. Each interface lives in the layer that owns it
(``models.base.Plant``, ``estimation.base.Estimator``, ``control.base.Controller``), so
there is no exception to the rule. Lazy imports inside functions count.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src" / "ampc"

#: Layer rank by module prefix (longest prefix wins).
RANKS = {
    "ampc.errors": 0,
    "ampc._validation": 0,
    "ampc.sets": 1,
    "ampc.invariance": 2,
    "ampc.lmi": 2,
    "ampc.models": 3,
    "ampc.estimation": 4,
    "ampc.control": 5,
    "ampc.sim": 6,
    "ampc.plots": 7,
    "ampc.experiments": 8,
    "ampc.cli": 9,
    "ampc.__main__": 10,
    "ampc": 0,  # the package root: its version only, imports nothing of ampc
}


def rank(module: str) -> int:
    best = max((p for p in RANKS if module == p or module.startswith(p + ".")), key=len)
    return RANKS[best]


def module_name(path: Path) -> str:
    parts = path.relative_to(SRC.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def absolute_targets(node: ast.ImportFrom, path: Path) -> set[str]:
    """The modules a ``from ... import ...`` reaches, with relative imports resolved.

    ``from .x import y`` in ``ampc/a/b.py`` is ``ampc.a.x``; ``from . import y`` is
    ``ampc.a.y`` (``y`` may be a submodule, so it counts as one); in a package's
    ``__init__`` the package itself is the anchor.
    """
    if node.level == 0:
        return {node.module} if node.module else set()
    package = module_name(path).split(".")
    if path.name != "__init__.py":
        package = package[:-1]
    anchor = package[: len(package) - (node.level - 1)]
    if node.module:
        return {".".join([*anchor, node.module])}
    return {".".join([*anchor, alias.name]) for alias in node.names}


def ampc_imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(encoding="utf-8"))
    found: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found |= {a.name for a in node.names if a.name.split(".")[0] == "ampc"}
        elif isinstance(node, ast.ImportFrom):
            found |= {m for m in absolute_targets(node, path) if m.split(".")[0] == "ampc"}
    # `import_module("ampc.x")` strings in lazy loaders are imports too
    for node in ast.walk(tree):
        if isinstance(node, ast.Constant) and isinstance(node.value, str):
            if node.value.startswith("ampc.") and " " not in node.value:
                found.add(node.value)
    return found


MODULES = sorted(SRC.rglob("*.py"))


@pytest.mark.parametrize("path", MODULES, ids=lambda p: module_name(p))
def test_module_imports_only_its_layer_or_lower(path: Path) -> None:
    me = module_name(path)
    higher = sorted(m for m in ampc_imports(path) if rank(m) > rank(me))
    assert not higher, f"{me} (layer {rank(me)}) imports higher layers: {higher}"


def test_relative_imports_are_resolved_to_their_layer() -> None:
    """A relative import is checked as the absolute module it names."""
    pkg = SRC / "control" / "tube"
    fake = pkg / "fake_module.py"
    tree = ast.parse("from ...experiments import registry\nfrom . import qp\nfrom .design import x")
    targets = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            targets |= absolute_targets(node, fake)
    assert targets == {"ampc.experiments", "ampc.control.tube.qp", "ampc.control.tube.design"}
    assert rank("ampc.experiments") > rank(module_name(fake))
