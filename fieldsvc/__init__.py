"""The field service: eq. (9) solved on the scenario's free space, sampled in batch.

Importing the package is light (numpy, shapely, the scenario model): meshing, the FEM
solve, plotting, the field set and the service are imported only when used.
"""

from fluidswarm.common.exports import lazy_exports
from fluidswarm.fieldsvc.electrostatic import DIRECTION_THRESHOLD, Field, FieldInfo
from fluidswarm.fieldsvc.regions import (
    REGION_BAND,
    REGION_FREE,
    REGION_NAMES,
    REGION_OBSTACLE,
    REGION_OUTSIDE,
)

__all__ = [
    "DIRECTION_THRESHOLD",
    "REGION_BAND",
    "REGION_FREE",
    "REGION_NAMES",
    "REGION_OBSTACLE",
    "REGION_OUTSIDE",
    "Field",
    "FieldInfo",
    "FieldService",
    "FieldSet",
    "serve",
]
_lazy, __getattr__, __dir__ = lazy_exports(
    __name__, {"FieldSet": "fieldset", "FieldService": "service", "serve": "service"}
)
