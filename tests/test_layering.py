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


def ampc_imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(encoding="utf-8"))
    found: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found |= {a.name for a in node.names if a.name.split(".")[0] == "ampc"}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            if node.module.split(".")[0] == "ampc":
                found.add(node.module)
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
