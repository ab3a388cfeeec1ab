"""The field service: eq. (9) solved on the scenario's free space, sampled in batch.

Importing the package is light (numpy, shapely, the scenario model): meshing, the FEM
solve and plotting are imported only when used.
"""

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
]
