"""The import contract: common/ at the bottom, agent/ and fieldsvc/ above it and blind to
each other, orchestrator/ on top. Checked statically (every import statement, also
inside functions) and dynamically (what importing a package really loads)."""

from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("common", "agent", "fieldsvc", "orchestrator")
FORBIDDEN = {
    "common": {"agent", "fieldsvc", "orchestrator"},
    "agent": {"fieldsvc", "orchestrator"},
    "fieldsvc": {"agent", "orchestrator"},
    "orchestrator": set(),
}


def imported_top_levels(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(a.name.split(".")[0] for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module.split(".")[0])
        elif isinstance(node, ast.Call) and getattr(node.func, "attr", "") == "import_module":
            if node.args and isinstance(node.args[0], ast.Constant):
                names.add(str(node.args[0].value).split(".")[0])
    return names


@pytest.mark.parametrize("package", PACKAGES)
def test_static_import_contract(package: str) -> None:
    files = sorted((ROOT / package).rglob("*.py"))
    assert files, f"{package}/ has no modules"
    bad = {
        str(f.relative_to(ROOT)): sorted(imported_top_levels(f) & FORBIDDEN[package]) for f in files
    }
    assert not {k: v for k, v in bad.items() if v}


def test_contract_checker_catches_a_violation(tmp_path: Path) -> None:
    f = tmp_path / "m.py"
    f.write_text("def f():\n    from orchestrator import physics\n")
    assert "orchestrator" in imported_top_levels(f)


@pytest.mark.parametrize("package", ["common", "agent", "fieldsvc"])
def test_runtime_import_loads_nothing_above(package: str) -> None:
    mods = [p.stem for p in (ROOT / package).glob("*.py") if p.stem != "__main__"]
    code = (
        "import importlib, json, sys\n"
        f"for m in {mods!r}:\n"
        f"    importlib.import_module('{package}.' + m if m != '__init__' else '{package}')\n"
        "print(json.dumps(sorted({n.split('.')[0] for n in sys.modules})))\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, check=True
    )
    loaded = set(json.loads(out.stdout.strip().splitlines()[-1]))
    assert not loaded & FORBIDDEN[package]
