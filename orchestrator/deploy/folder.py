"""The scenario folder of a deployment (docs/deploy.md, "The controller"): the resolved
scenario and, for a `file` controller, a copy of the controller's file beside it,
mounted read-only at /scenario in every container that reads them (the orchestrator,
the field service, the robots; on a swarm, the same files as swarm configs).

The scenario in the folder names the copy by its file name (`file = "x.py"`, relative
to the scenario's folder): the orchestrator's container resolves it to /scenario/x.py
and tells every robot that path and the sha256 of its own copy; each robot loads the
copy at that path and refuses an assignment whose hash is not its copy's (agent/
process.py), so a run never mixes two versions of one controller. A shipped controller,
or a `package.module:Class` of the fluidswarm package, is in the image: nothing is
copied. A module of another package is not in the image and is refused here, before
anything is built. Whether the controller uses the field decides whether the field
service runs at all.
"""

from __future__ import annotations

import hashlib
import shutil
from pathlib import Path
from typing import NamedTuple

from fluidswarm.agent import controllers
from fluidswarm.common.scenario import Scenario
from fluidswarm.orchestrator import loading
from fluidswarm.orchestrator.deploy.image import DeployError

MOUNTED_AT = "/scenario"
"""Where the containers see the scenario folder (docker/compose.yaml)."""
SCENARIO_FILE = "scenario.toml"
IMAGE_PACKAGE = "fluidswarm"
"""The one package of the image with controllers in it (besides its dependencies)."""


class Folder(NamedTuple):
    """A deployment's scenario folder, written: the scenario file, the controller's copy
    (None: its controller is in the image), what the robots run (its name, where it is,
    the metrics `fluidswarm run` prints of it) and whether it uses the field (no field:
    no field service is started)."""

    path: Path
    scenario: Path
    controller: Path | None
    name: str
    source: str
    headline: tuple
    uses_field: bool

    def describe(self) -> str:
        """One line for deploy's output: the controller, where it comes from, the field."""
        field = "a field service" if self.uses_field else "no field service (it uses no field)"
        if self.controller is None:
            where = "shipped" if self.source in controllers.SHIPPED else "in the image"
            return f'controller {self.name} (use = "{self.source}", {where}); {field}'
        digest = hashlib.sha256(self.controller.read_bytes()).hexdigest()
        return (
            f'controller {self.name} (file = "{self.source}", sha256 {digest[:16]}..., '
            f"{MOUNTED_AT}/{self.controller.name} in the containers); {field}"
        )


def check(scn: Scenario) -> None:
    """DeployError if the containers could not load the resolved scenario's controller:
    a module of a package that is not in the image (said before anything is built)."""
    spec = loading.spec_in(scn, None)
    _in_image(spec, "controller", '[controller] file = "path/to/controller.py"')
    others = [(f"controller.groups[{i}]", g) for i, g in enumerate(scn.controller.groups)]
    others += [(f"faults[{i}]", f) for i, f in enumerate(scn.faults) if f.kind == "compromise"]
    for key, g in others:
        if g.file is not None:
            raise DeployError(
                f"{key}.file: deploy copies only the run's own controller file into the "
                f"containers; name a controller of the image ({key}.use), or run it with "
                "fluidswarm run --engine processes"
            )
        if g.use is not None:
            _in_image(loading.spec_in(scn, None, g), f"{key}.use", "")


def _in_image(spec: controllers.Spec, key: str, instead: str) -> None:
    """DeployError if a controller named by `use` is in a module the image lacks."""
    module = controllers.SHIPPED.get(spec.use, spec.use).partition(":")[0]
    if not spec.file and module.split(".")[0] != IMAGE_PACKAGE:
        advice = (
            f"; name the controller's file instead ({instead}): deploy copies it into the "
            "containers"
            if instead
            else ""
        )
        raise DeployError(
            f"{key} {spec.use!r}: the image has fluidswarm and its dependencies, not the "
            f"module {module}{advice}"
        )


def write(scn: Scenario, path: Path) -> Folder:
    """The scenario folder of a resolved scenario in `path` (an empty folder)."""
    check(scn)
    cls = loading.controller_of(scn)
    spec = loading.spec_in(scn, None)
    copy = None
    if spec.file:
        source = Path(spec.file)
        copy = path / (source.name if source.name != SCENARIO_FILE else f"controller-{source.name}")
        shutil.copyfile(source, copy)
        copy.chmod(0o644)
        named = copy.name + (f":{spec.cls}" if spec.cls else "")
        scn = scn.model_copy(
            update={"controller": scn.controller.model_copy(update={"file": named})}
        )
        what = str(spec)
    else:
        what = spec.use
    scenario = path / SCENARIO_FILE
    scenario.write_text(scn.to_toml())
    return Folder(path, scenario, copy, cls.name, what, cls.headline, bool(cls.uses_field))
