"""A package's interface loaded on first use: the `__getattr__` and `__dir__` of a
subpackage's `__init__.py`, so that naming what a package offers (its `__all__`) loads
none of it until a name is asked for (a robot process imports agent/ and common/, and
must load nothing heavy; tests/test_layering.py). Imports nothing but importlib.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from typing import Any


def lazy_exports(
    package: str, where: dict[str, str]
) -> tuple[list[str], Callable[[str], Any], Callable[[], list[str]]]:
    """`__all__`, `__getattr__` and `__dir__` of `package`: each name of `where` is
    loaded from the submodule it maps to (relative to the package; the submodule itself
    where the name is the submodule's)."""
    names = sorted(where)
    namespace = importlib.import_module(package).__dict__

    def __getattr__(name: str) -> Any:
        module = where.get(name)
        if module is None:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        loaded = importlib.import_module(f"{package}.{module}")
        value = loaded if module == name else getattr(loaded, name)
        namespace[name] = value
        return value

    def __dir__() -> list[str]:
        return sorted({*namespace, *names})

    return names, __getattr__, __dir__
