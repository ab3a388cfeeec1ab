"""What a robot senses of its own state: the true state plus localisation noise.

The scenario's `[sensing]` table gives the standard deviations (position in m, velocity
in m/s, per axis). The noise is a keyed Gaussian draw (common.streams) identified by
(seed, tick, robot slot, axis): the same in both engines and for any batch of robots.
The orchestrator applies it: it owns the truth, and a robot only ever gets the sensed
values (its controller and its field query use them; its radio layer uses the truth).
"""

from __future__ import annotations

import numpy as np

from fluidswarm.common import streams
from fluidswarm.common.scenario import Sensing

_AXES = np.arange(2)


def sense(
    sensing: Sensing, seed: int, tick: int, x: np.ndarray, v: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Sensed (x, v), each (N, 2), of the true x, v (N, 2) at `tick` (slots 0..N-1)."""
    if sensing.position_noise == 0.0 and sensing.velocity_noise == 0.0:
        return x, v
    slots = np.arange(len(x))[:, None]
    if sensing.position_noise > 0.0:
        x = x + sensing.position_noise * streams.normal(seed, "sensing/x", tick, slots, _AXES)
    if sensing.velocity_noise > 0.0:
        v = v + sensing.velocity_noise * streams.normal(seed, "sensing/v", tick, slots, _AXES)
    return x, v
