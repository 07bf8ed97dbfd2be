"""docs/architecture.md's import table, checked statically: every module's imports (AST, no subprocess).

The table (docs/architecture.md "Layout"; shared/ is not part of a clone, so it is restated here). Imports go
one way: workflows -> evaluation -> clients -> sncm.

| folder | never imports |
| sncm/ | torch, fastapi; onnxruntime / openvino only in the runner, and only inside functions (lazily) |
| training/ | sncm.service, the clients, evaluation, workflows |
| export/ | sncm.service, the clients, evaluation, workflows |
| service/ | torch, sncm.training, sncm.export, the clients, evaluation, workflows |
| simulator/ | torch, sncm.service, sncm.training, the clients, evaluation, workflows |
| clients/ | torch, sncm.training, sncm.export, sncm.service, sncm.simulator (except the CARLA agent's
  frame conversion, lazily), evaluation, workflows |
| evaluation/ | torch, sncm.training, sncm.export, sncm.service, workflows |
| workflows/ | torch, sncm.training, sncm.export at module level (the demo, the study and
  sncm-visualize import them inside functions) |
"""

from __future__ import annotations

import ast
import re
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PARTS = {
    "sncm": "sncm",
    "monitor": "sncm.monitor",
    "training": "sncm.training",
    "export": "sncm.export",
    "service": "sncm.service",
    "simulator": "sncm.simulator",
    "clients": "sncm.clients",
    "evaluation": "sncm.evaluation",
    "workflows": "sncm.workflows",
}
ABOVE_CLIENTS = ("sncm.evaluation", "sncm.workflows")
NEVER = {
    "sncm": (
        "torch",
        "fastapi",
        "onnxruntime",
        "openvino",
        "sncm.training",
        "sncm.service",
        "sncm.clients",
        *ABOVE_CLIENTS,
    ),
    "monitor": (
        "torch",
        "fastapi",
        "onnxruntime",
        "sncm.training",
        "sncm.export",
        "sncm.service",
        "sncm.simulator",
        "sncm.clients",
        *ABOVE_CLIENTS,
    ),
    "training": ("sncm.service", "sncm.clients", *ABOVE_CLIENTS),
    "export": ("sncm.service", "sncm.clients", *ABOVE_CLIENTS),
    "service": ("torch", "sncm.training", "sncm.export", "sncm.clients", *ABOVE_CLIENTS),
    "simulator": ("torch", "sncm.service", "sncm.training", "sncm.clients", *ABOVE_CLIENTS),
    "clients": ("torch", "sncm.training", "sncm.export", "sncm.service", "sncm.simulator", *ABOVE_CLIENTS),
    "evaluation": ("torch", "sncm.training", "sncm.export", "sncm.service", "sncm.workflows"),
    "workflows": ("torch", "sncm.training", "sncm.export"),
}
# (folder, module file) -> names it may import, but only inside a function (lazily)
LAZY_OK = {
    ("sncm", "runtime.py"): ("onnxruntime", "openvino"),
    ("clients", "carla_agent.py"): ("sncm.simulator",),
    ("workflows", "demo.py"): ("sncm.training", "sncm.export"),
    ("workflows", "study.py"): ("sncm.training", "sncm.export"),
    ("workflows", "study_assemble.py"): ("sncm.training",),  # a job's checkpoint and curves (sncm study job)
    ("workflows", "visualize.py"): ("torch", "sncm.training"),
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


def _modules(folder: str) -> list[Path]:
    """A part's modules; ``examples/`` folders are users' programs (clients/examples stands in for a
    user's simulator loop and imports the embedded simulator), not the part's code."""
    return sorted(p for p in (ROOT / folder).rglob("*.py") if "examples" not in p.relative_to(ROOT).parts)


@pytest.mark.parametrize("folder", sorted(PARTS))
def test_parts_import_only_what_design_allows(folder):
    bad = []
    files = _modules(folder)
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
    assert not bad, "imports docs/architecture.md forbids:\n" + "\n".join(bad)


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


def _extra_closure(extras: dict, name: str) -> set[str]:
    """The distribution names an extra installs (following ``sncm[...]`` references)."""
    out: set[str] = set()
    for req in extras[name]:
        dist = re.split(r"[<>=\[;! ]", req, maxsplit=1)[0].lower()
        if dist == "sncm":
            for sub in re.search(r"\[(.*)\]", req).group(1).split(","):
                out |= _extra_closure(extras, sub.strip())
        else:
            out.add(dist)
    return out


# import name -> distribution
_DIST = {"PIL": "pillow", "yaml": "pyyaml"}
_STDLIB_OR_OURS = {"sncm", "__future__"}


def _third_party_imports(folder: str, eager_only: bool) -> set[str]:
    import sys

    names = set()
    for path in _modules(folder):
        tree = ast.parse(path.read_text(), filename=str(path))
        eager = _module_level(tree)
        for node in ast.walk(tree):
            if eager_only and id(node) not in eager:
                continue
            if isinstance(node, ast.Import):
                top = [a.name.split(".")[0] for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                top = [node.module.split(".")[0]]
            else:
                continue
            names |= {t for t in top if t not in sys.stdlib_module_names and t not in _STDLIB_OR_OURS}
    return {_DIST.get(n, n).lower() for n in names}


@pytest.mark.parametrize(
    ("extra", "folder", "never"),
    [
        ("clients", "clients", {"gymnasium", "h5py", "torch", "matplotlib"}),
        ("evaluation", "evaluation", {"torch"}),
    ],
)
def test_extras_follow_the_imports(extra, folder, never):
    """A user who installs only the client gets neither the simulator's packages nor torch, and what
    each room imports at module level is in its extra (or the base dependencies)."""
    doc = tomllib.loads((ROOT / "pyproject.toml").read_text())
    extras = doc["project"]["optional-dependencies"]
    base = {re.split(r"[<>=\[; ]", d, maxsplit=1)[0].lower() for d in doc["project"]["dependencies"]}
    installs = _extra_closure(extras, extra) | base
    assert not (installs & never), f"{extra} installs {sorted(installs & never)}"
    missing = _third_party_imports(folder, eager_only=True) - installs
    assert not missing, f"{folder}/ imports {sorted(missing)} at module level, not in .[{extra}]"


MAX_MODULE_LINES, MAX_FUNCTION_LINES = 600, 80


@pytest.mark.parametrize("folder", ["monitor", "evaluation"])
def test_modules_and_functions_stay_small(folder):
    """The monitor's room and the evaluation: no module over ~600 lines, no function over 80."""
    big = []
    for path in sorted((ROOT / folder).rglob("*.py")):
        src = path.read_text()
        if len(src.splitlines()) > MAX_MODULE_LINES:
            big.append(f"{path.name}: {len(src.splitlines())} lines")
        for node in ast.walk(ast.parse(src)):
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                n = node.end_lineno - node.lineno + 1
                if n > MAX_FUNCTION_LINES:
                    big.append(f"{path.name}: {node.name}() {n} lines")
    assert not big, big
