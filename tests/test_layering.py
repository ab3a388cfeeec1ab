"""The import contract, checked statically (every import statement, also inside
functions) and at run time (what importing a package really loads):

- fluidswarm.common at the bottom; agent and fieldsvc above it and blind to each other;
  orchestrator on top;
- inside orchestrator: sim never imports emulation or lab, lab never imports emulation;
- the robot process is lean: `fluidswarm agent` loads no scipy, shapely, pydantic,
  skfem or matplotlib;
- `import fluidswarm` (the public API) loads nothing of the package, and a user's
  controller, which imports the controller interface from it, loads robot code only;
- no import cycle anywhere in the project, counting imports inside functions too (a
  lazy import that closes a cycle still makes two modules one concern).
"""

from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
TOP = "fluidswarm"
FOLDERS = {
    "common": "common",
    "agent": "agent",
    "fieldsvc": "fieldsvc",
    "orchestrator": "orchestrator",
}
FORBIDDEN = {
    "common": {"agent", "fieldsvc", "orchestrator"},
    "agent": {"fieldsvc", "orchestrator"},
    "fieldsvc": {"agent", "orchestrator"},
    "orchestrator": set(),
}
# Inside orchestrator: subpackage -> subpackages it must not import.
ROOMS = {
    "sim": {"emulation", "lab", "deploy", "commands", "view"},
    "lab": {"emulation", "deploy", "view"},
    "view": {"emulation", "deploy", "commands"},
}


def module_name(path: Path) -> str:
    rel = path.relative_to(ROOT).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join([TOP, *parts])


def project_modules() -> dict[str, Path]:
    files = [f for folder in FOLDERS for f in sorted((ROOT / folder).rglob("*.py"))]
    return {module_name(f): f for f in files}


def imports_of(path: Path, executed_only: bool = False) -> set[str]:
    """Every module `path` imports (absolute names; `from a import b` gives a and a.b),
    also inside functions; executed_only leaves out `if TYPE_CHECKING:` blocks."""
    tree = ast.parse(path.read_text(), filename=str(path))
    names: set[str] = set()

    def visit(node: ast.AST) -> None:
        if executed_only and isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            return
        if isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module)
            names.update(f"{node.module}.{a.name}" for a in node.names)
        elif isinstance(node, ast.Call) and getattr(node.func, "attr", "") == "import_module":
            if node.args and isinstance(node.args[0], ast.Constant):
                names.add(str(node.args[0].value))
        for child in ast.iter_child_nodes(node):
            visit(child)

    visit(tree)
    return names


def package_of(name: str) -> str | None:
    parts = name.split(".")
    return parts[1] if len(parts) > 1 and parts[0] == TOP else None


def room_of(name: str) -> str | None:
    parts = name.split(".")
    return parts[2] if len(parts) > 2 and parts[:2] == [TOP, "orchestrator"] else None


def test_no_top_level_names_but_fluidswarm() -> None:
    """Every project import goes through the one installed name."""
    bare = set(FOLDERS) | {"scenarios", "docker"}
    offenders = {
        str(p.relative_to(ROOT)): sorted(n for n in imports_of(p) if n.split(".")[0] in bare)
        for p in [
            *project_modules().values(),
            *sorted((ROOT / "tests").glob("*.py")),
            *sorted((ROOT / "tests" / "support").glob("*.py")),
        ]
    }
    assert not {k: v for k, v in offenders.items() if v}


@pytest.mark.parametrize("package", sorted(FOLDERS))
def test_static_import_contract(package: str) -> None:
    files = {n: p for n, p in project_modules().items() if package_of(n) == package}
    assert files, f"{package}/ has no modules"
    bad = {
        str(p.relative_to(ROOT)): sorted(
            n for n in imports_of(p) if package_of(n) in FORBIDDEN[package]
        )
        for p in files.values()
    }
    assert not {k: v for k, v in bad.items() if v}


@pytest.mark.parametrize("room", sorted(ROOMS))
def test_orchestrator_rooms(room: str) -> None:
    files = {n: p for n, p in project_modules().items() if room_of(n) == room}
    assert files, f"orchestrator/{room}/ has no modules"
    bad = {
        str(p.relative_to(ROOT)): sorted(n for n in imports_of(p) if room_of(n) in ROOMS[room])
        for p in files.values()
    }
    assert not {k: v for k, v in bad.items() if v}


def import_graph() -> dict[str, set[str]]:
    """Import edges between project modules (executed imports, also in functions)."""
    modules = project_modules()
    graph: dict[str, set[str]] = {}
    for name, path in modules.items():
        targets = set()
        for imported in imports_of(path, executed_only=True):
            # `from pkg import mod` names pkg.mod; `from mod import obj` names mod.obj.
            while imported and imported not in modules:
                imported = imported.rpartition(".")[0]
            # A module's own ancestor packages are imported before it anyway.
            if imported and not (name == imported or name.startswith(imported + ".")):
                targets.add(imported)
        graph[name] = targets
    return graph


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One cycle of the directed graph, as a list of nodes, or None."""
    state: dict[str, int] = {}  # 1 on the stack, 2 done
    stack: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        stack.append(node)
        for nxt in sorted(graph.get(node, ())):
            if state.get(nxt) == 1:
                return [*stack[stack.index(nxt) :], nxt]
            if nxt not in state and (found := visit(nxt)):
                return found
        stack.pop()
        state[node] = 2
        return None

    for node in sorted(graph):
        if node not in state and (found := visit(node)):
            return found
    return None


def test_no_import_cycle() -> None:
    graph = import_graph()
    assert find_cycle(graph) is None, " -> ".join(find_cycle(graph) or [])


def test_cycle_finder_finds_one() -> None:
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": set()}) is None


def test_contract_checker_catches_a_violation(tmp_path: Path) -> None:
    f = tmp_path / "m.py"
    f.write_text("def f():\n    from fluidswarm.orchestrator import physics\n")
    assert package_of(next(iter(imports_of(f)))) == "orchestrator"


def loaded_after(code: str) -> set[str]:
    out = subprocess.run(
        [sys.executable, "-c", code + "\nprint(json.dumps(sorted(sys.modules)))"],
        cwd="/",
        capture_output=True,
        text=True,
        check=True,
    )
    return set(json.loads(out.stdout.strip().splitlines()[-1]))


@pytest.mark.processes
@pytest.mark.parametrize("package", ["common", "agent", "fieldsvc"])
def test_runtime_import_loads_nothing_above(package: str) -> None:
    # A __main__ module runs its program when imported (a robot would start and wait).
    mods = [n for n in project_modules() if package_of(n) == package and not n.endswith("__main__")]
    loaded = loaded_after(
        "import importlib, json, sys\n" + "".join(f"importlib.import_module({m!r})\n" for m in mods)
    )
    assert not {package_of(n) for n in loaded} & FORBIDDEN[package]


@pytest.mark.processes
def test_the_public_api_loads_what_is_used_only() -> None:
    """`import fluidswarm` runs before every module of the package: it loads none of it.
    A controller's imports (`from fluidswarm import Controller, Param, Action`) load the
    controller interface and what it needs, no numpy, no orchestrator, no pydantic."""
    bare = loaded_after("import json, sys\nimport fluidswarm")
    assert {n for n in bare if n.startswith("fluidswarm.")} == set()
    assert "numpy" not in bare
    interface = loaded_after(
        "import json, sys\nfrom fluidswarm import Action, Controller, Param, Robot, Heard"
    )
    ours = {n for n in interface if n.startswith("fluidswarm.")}
    assert ours <= {
        "fluidswarm.agent",
        "fluidswarm.agent.controller",
        "fluidswarm.common",
        "fluidswarm.common.exports",  # the packages' lazy __all__: importlib only
        "fluidswarm.common.streams",
    }, sorted(ours)
    assert not interface & {"numpy", "scipy", "pydantic", "zenoh", "shapely"}


@pytest.mark.processes
def test_lab_loads_no_emulation() -> None:
    mods = [n for n in project_modules() if room_of(n) == "lab"]
    loaded = loaded_after(
        "import importlib, json, sys\n" + "".join(f"importlib.import_module({m!r})\n" for m in mods)
    )
    assert not {n for n in loaded if room_of(n) == "emulation"}
