"""The shipped controllers by name, and how any controller is found: by name, by
`package.module:Class`, or in a Python file (the scenario's [controller] table).

Shipped: `sph` (the paper's law, the default), `flocking` (Olfati-Saber 2006, Algorithm
2), `consensus` (discrete-time average consensus) and `resilient_consensus` (W-MSR,
LeBlanc et al. 2013); and the adversaries `stubborn` and `noise`, which beacon in the
run's controller's layout and run in [[controller.groups]] entries; `spoof` runs the
run's own controller and shifts its beacon. A controller is loaded where it
runs: by the orchestrator (its declarations, the in-process engine, its metrics) and by
every robot process, which checks that its copy of the source is the orchestrator's
(`source_hash`).
"""

from __future__ import annotations

import difflib
import hashlib
import importlib
import importlib.util
import inspect
import sys
from pathlib import Path
from typing import NamedTuple

from fluidswarm.agent.controller import Controller
from fluidswarm.common.errors import ScenarioError

__all__ = [
    "DEFAULT",
    "SHIPPED",
    "ControllerLoadError",
    "Spec",
    "load",
    "register",
    "source_hash",
    "spec_of",
]

SHIPPED = {
    "sph": "fluidswarm.agent.controllers.sph:Sph",
    "flocking": "fluidswarm.agent.controllers.flocking:Flocking",
    "consensus": "fluidswarm.agent.controllers.consensus:Consensus",
    "resilient_consensus": ("fluidswarm.agent.controllers.resilient_consensus:ResilientConsensus"),
    "stubborn": "fluidswarm.agent.controllers.adversaries:Stubborn",
    "noise": "fluidswarm.agent.controllers.adversaries:Noise",
    "spoof": "fluidswarm.agent.controllers.adversaries:Spoof",
}
DEFAULT = "sph"


class ControllerLoadError(ScenarioError):
    """A controller that cannot be found or loaded: the message names the name, module
    or file, and what is wrong."""


class Spec(NamedTuple):
    """Where a controller is: `use` a shipped name or `package.module:Class`, or `file`
    an absolute path to a Python file with `cls` the class's name in it ("" when the file
    defines exactly one controller)."""

    use: str = DEFAULT
    file: str = ""
    cls: str = ""

    def __str__(self) -> str:
        if self.file:
            return f"{self.file}{':' + self.cls if self.cls else ''}"
        return self.use


_loaded: dict[Spec, type[Controller]] = {}


def load(spec: Spec) -> type[Controller]:
    """The controller class at `spec` (loaded once per process)."""
    found = _loaded.get(spec)
    if found is None:
        found = _loaded[spec] = _from_file(spec) if spec.file else _from_use(spec.use)
    return found


def _from_use(use: str) -> type[Controller]:
    target = SHIPPED.get(use, use)
    if ":" not in target:
        near = difflib.get_close_matches(use, list(SHIPPED), n=1, cutoff=0.6)
        hint = f"; did you mean {near[0]}?" if near else ""
        raise ControllerLoadError(
            f"unknown controller {use!r}: use one of {', '.join(SHIPPED)}, "
            f'package.module:Class, or file = "my_controller.py"{hint}'
        )
    module_name, _, attr = target.partition(":")
    try:
        module = importlib.import_module(module_name)
    except Exception as err:  # the user's module may raise anything while importing
        raise ControllerLoadError(
            f"controller {use!r}: cannot import module {module_name}: {type(err).__name__}: {err}"
        ) from None
    cls = module
    for part in attr.split("."):
        cls = getattr(cls, part, None)
        if cls is None:
            raise ControllerLoadError(f"controller {use!r}: module {module_name} has no {attr}")
    return _checked(cls, f"controller {use!r}")


def _from_file(spec: Spec) -> type[Controller]:
    path = Path(spec.file)
    if not path.is_file():
        raise ControllerLoadError(f"controller file {path}: no such file")
    digest = hashlib.sha256(path.read_bytes()).hexdigest()[:16]
    name = f"fluidswarm_controller_{path.stem}_{digest}"
    module = sys.modules.get(name)
    if module is None:
        loader_spec = importlib.util.spec_from_file_location(name, path)
        if loader_spec is None or loader_spec.loader is None:
            raise ControllerLoadError(f"controller file {path}: not a Python file")
        module = importlib.util.module_from_spec(loader_spec)
        sys.modules[name] = module  # dataclasses and pickling look a class's module up
        try:
            loader_spec.loader.exec_module(module)
        except Exception as err:  # whatever the user's file raises while importing
            del sys.modules[name]
            where = _traceback_line(err, path)
            raise ControllerLoadError(
                f"controller file {path}: does not import{where}: {type(err).__name__}: {err}"
            ) from None
    found = [
        v
        for v in vars(module).values()
        if isinstance(v, type)
        and issubclass(v, Controller)
        and v is not Controller
        and v.__module__ == module.__name__
    ]
    if spec.cls:
        chosen = [c for c in found if c.__name__ == spec.cls]
        if not chosen:
            names = ", ".join(c.__name__ for c in found) or "none"
            raise ControllerLoadError(
                f"controller file {path}: defines no controller class {spec.cls!r} "
                f"(its controllers: {names})"
            )
        return _checked(chosen[0], f"controller file {path}")
    if not found:
        raise ControllerLoadError(
            f"controller file {path}: defines no controller (a subclass of fluidswarm.Controller)"
        )
    if len(found) > 1:
        names = ", ".join(c.__name__ for c in found)
        raise ControllerLoadError(
            f"controller file {path}: defines several controllers ({names}): say which "
            'with [controller] class = "Name"'
        )
    return _checked(found[0], f"controller file {path}")


def _traceback_line(err: BaseException, path: Path) -> str:
    """ " at line N" of `path` where `err` was raised while importing it ("" if unknown)."""
    line = getattr(err, "lineno", None) if isinstance(err, SyntaxError) else None
    tb = err.__traceback__
    while tb is not None:
        if Path(tb.tb_frame.f_code.co_filename) == path:
            line = tb.tb_lineno
        tb = tb.tb_next
    return f" (line {line})" if line else ""


def _checked(cls: object, what: str) -> type[Controller]:
    if not (isinstance(cls, type) and issubclass(cls, Controller)):
        raise ControllerLoadError(f"{what}: {cls!r} is not a subclass of fluidswarm.Controller")
    return cls


def spec_of(cls: type[Controller]) -> Spec:
    """The Spec a robot process loads `cls` by: a shipped name, the module of a class of
    the fluidswarm package, else the file that defines it (a class defined inside a
    function cannot be loaded elsewhere: ControllerLoadError)."""
    for name, target in SHIPPED.items():
        module_name, _, attr = target.partition(":")
        if cls.__module__ == module_name and cls.__qualname__ == attr:
            return Spec(name)
    if "<locals>" in cls.__qualname__:
        raise ControllerLoadError(
            f"controller {cls.__qualname__}: defined inside a function, a robot process "
            "cannot load it: define it at the top level of a module"
        )
    if cls.__module__.startswith("fluidswarm."):
        return Spec(f"{cls.__module__}:{cls.__qualname__}")
    path = _source_file(cls)
    spec = Spec("", str(Path(path).resolve()), cls.__qualname__)
    _loaded.setdefault(spec, cls)
    return spec


def register(cls: type[Controller]) -> Spec:
    """Make `cls` loadable in this process under its module:qualname (a class given
    directly that no other process could load, e.g. one defined in a function)."""
    spec = Spec(f"{cls.__module__}:{cls.__qualname__}")
    _loaded[spec] = cls
    return spec


def source_hash(cls: type[Controller]) -> str:
    """sha256 (hex) of the source file that defines `cls`: a robot refuses to run a
    controller whose file differs from the orchestrator's."""
    return hashlib.sha256(Path(_source_file(cls)).read_bytes()).hexdigest()


def _source_file(cls: type[Controller]) -> str:
    """The file that defines `cls`, or ControllerLoadError (a class typed at a prompt or
    given to `python -c` has none: a robot process could not load it)."""
    try:
        path = inspect.getsourcefile(cls)
    except (OSError, TypeError):
        path = None
    if path is None:
        raise ControllerLoadError(
            f"controller {cls.__qualname__}: its source file is unknown (defined at a prompt "
            "or in `python -c`?): a robot process could not load it; write it in a file"
        )
    return path
