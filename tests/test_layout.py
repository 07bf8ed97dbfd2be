"""DESIGN.md's import table, checked statically: every module's imports (AST, no subprocess).

The table (DESIGN.md "Layout"; shared/ is not part of a clone, so it is restated here):

| folder | never imports |
| sncm/ | torch, fastapi; onnxruntime / openvino only in the runner, and only inside functions (lazily) |
| training/ | sncm.service, sncm.clients |
| export/ | sncm.service |
| service/ | torch, sncm.training, sncm.export |
| simulator/ | torch, sncm.service |
| clients/ | torch at module level; inside functions only in the modules that drive training or read
  checkpoints (the demo, the study, sncm-visualize), which import sncm.training / torch lazily |
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PARTS = {
    "sncm": "sncm",
    "training": "sncm.training",
    "export": "sncm.export",
    "service": "sncm.service",
    "simulator": "sncm.simulator",
    "clients": "sncm.clients",
}
NEVER = {
    "sncm": ("torch", "fastapi", "onnxruntime", "openvino", "sncm.training", "sncm.service", "sncm.clients"),
    "training": ("sncm.service", "sncm.clients"),
    "export": ("sncm.service", "sncm.clients"),
    "service": ("torch", "sncm.training", "sncm.export", "sncm.clients"),
    "simulator": ("torch", "sncm.service", "sncm.training", "sncm.clients"),
    "clients": ("torch", "sncm.training", "sncm.export", "sncm.service"),
}
# (folder, module file) -> names it may import, but only inside a function (lazily)
LAZY_OK = {
    ("sncm", "runtime.py"): ("onnxruntime", "openvino"),
    ("clients", "demo.py"): ("sncm.training", "sncm.export"),
    ("clients", "study.py"): ("sncm.training", "sncm.export"),
    ("clients", "visualize.py"): ("torch", "sncm.training"),
}


def _module_level(tree: ast.Module) -> set[int]:
    """ids of import nodes that run at import time (module body, including try/if blocks at top level)."""
    out: set[int] = set()

    def visit(stmts):
        for s in stmts:
            if isinstance(s, ast.Import | ast.ImportFrom):
                out.add(id(s))
            elif isinstance(s, ast.If | ast.Try | ast.With):
                for field in ("body", "orelse", "finalbody", "handlers"):
                    for sub in getattr(s, field, []) or []:
                        visit(sub.body if isinstance(sub, ast.ExceptHandler) else [sub])

    visit(tree.body)
    return out


def _matches(name: str, banned: str) -> bool:
    return name == banned or name.startswith(banned + ".")


@pytest.mark.parametrize("folder", sorted(PARTS))
def test_parts_import_only_what_design_allows(folder):
    bad = []
    files = sorted((ROOT / folder).rglob("*.py"))
    assert files, f"no modules in {folder}/"
    for path in files:
        tree = ast.parse(path.read_text(), filename=str(path))
        eager = _module_level(tree)
        lazy_ok = LAZY_OK.get((folder, path.name), ())
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                names = [node.module]
            else:
                continue
            for name in names:
                for banned in NEVER[folder]:
                    if _matches(name, banned) and not (
                        id(node) not in eager and any(_matches(name, b) for b in lazy_ok)
                    ):
                        bad.append(f"{path.relative_to(ROOT)}:{node.lineno} imports {name}")
    assert not bad, "imports DESIGN.md forbids:\n" + "\n".join(bad)


def test_the_checker_sees_a_forbidden_import(tmp_path):
    """The checker itself: an eager torch import in a service-like module is caught, a lazy one allowed where listed."""
    tree = ast.parse("import numpy\nimport torch\n\ndef f():\n    import onnxruntime\n")
    eager = _module_level(tree)
    found = [
        (n, id(node) in eager)
        for node in ast.walk(tree)
        if isinstance(node, ast.Import)
        for n in [node.names[0].name]
    ]
    assert ("torch", True) in found and ("onnxruntime", False) in found
