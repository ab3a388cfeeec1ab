"""Each subpackage's interface (docs/architecture.md, "Each package's interface"): its
`__all__` names what it offers, every name resolves, the docs list the same names, and
naming them loads nothing (common/exports.py)."""

from __future__ import annotations

import importlib
import json
import re
import subprocess
import sys
from pathlib import Path
from types import ModuleType

import pytest

ROOT = Path(__file__).resolve().parent.parent
TOPS = ("agent", "common", "fieldsvc", "orchestrator")
PACKAGES = sorted(
    "fluidswarm." + ".".join(init.parent.relative_to(ROOT).parts)
    for top in TOPS
    for init in (ROOT / top).rglob("__init__.py")
)


def documented() -> dict[str, set[str]]:
    text = (ROOT / "docs" / "architecture.md").read_text()
    section = text.split("## Each package's interface", 1)[1].split("\n## ", 1)[0]
    rows = re.findall(r"^\| `(fluidswarm[\w.]*)` \| (.*) \|$", section, flags=re.M)
    return {package: set(re.findall(r"`(\w+)`", names)) for package, names in rows}


def test_every_subpackage_is_found() -> None:
    assert "fluidswarm.agent" in PACKAGES and "fluidswarm.orchestrator.sim" in PACKAGES
    assert len(PACKAGES) >= 11


@pytest.mark.parametrize("name", PACKAGES)
def test_every_name_in_all_resolves(name: str) -> None:
    package = importlib.import_module(name)
    names = package.__all__
    assert names, f"{name} names no interface"
    assert len(set(names)) == len(names), f"{name}.__all__ names one twice"
    for attr in names:
        value = getattr(package, attr)
        if isinstance(value, ModuleType):
            assert value.__name__ == f"{name}.{attr}"
        else:
            assert getattr(value, "__name__", attr) in (attr, None) or attr.isupper()
        assert attr in dir(package)
        exec(f"from {name} import {attr}", {})  # the way a reader imports it


@pytest.mark.parametrize("name", PACKAGES)
def test_the_docs_list_each_package_s_interface(name: str) -> None:
    table = documented()
    assert name in table, f"docs/architecture.md does not list {name}'s interface"
    package = importlib.import_module(name)
    assert table[name] == set(package.__all__), (
        f"{name}: only in __all__ {sorted(set(package.__all__) - table[name])}, "
        f"only in the docs {sorted(table[name] - set(package.__all__))}"
    )


def test_the_docs_list_no_other_package() -> None:
    assert set(documented()) == set(PACKAGES)


def test_an_unknown_name_is_an_attribute_error() -> None:
    # So that `from package import submodule` still finds a submodule not named in __all__.
    sim = importlib.import_module("fluidswarm.orchestrator.sim")
    with pytest.raises(AttributeError, match="no attribute 'nothing_here'"):
        sim.nothing_here  # noqa: B018
    from fluidswarm.orchestrator.sim import proximity

    assert proximity.__name__ == "fluidswarm.orchestrator.sim.proximity"


EAGER = ("fluidswarm.fieldsvc", "fluidswarm.agent.controllers")
"""The two that hold names of their own (the field, the controllers' registry)."""


@pytest.mark.processes
@pytest.mark.parametrize("name", [p for p in PACKAGES if p not in EAGER])
def test_naming_an_interface_loads_none_of_it(name: str) -> None:
    code = (
        f"import json, sys, {name}\n"
        f"names = {name}.__all__, dir({name})\n"
        "print(json.dumps(sorted(sys.modules)))"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], cwd="/", capture_output=True, text=True, check=True
    )
    loaded = {
        m for m in json.loads(out.stdout.strip().splitlines()[-1]) if m.startswith("fluidswarm")
    }
    parts = name.split(".")
    packages = {".".join(parts[:i]) for i in range(1, len(parts) + 1)}
    assert loaded <= packages | {"fluidswarm.common", "fluidswarm.common.exports"}, sorted(
        loaded - packages
    )
