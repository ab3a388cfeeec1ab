"""The fields of a run with movers in them (docs/model.md, "Movers in the field").

A mover's path is scripted (common/movers.py), so where every mover will be is known
before the run. The field is solved ahead with the movers as obstacles where they are
at sample times 0, s, 2 s, ... up to the run's duration, s = `field.mover_spacing` over
the fastest mover's speed (no mover moves farther than the spacing between two samples);
consecutive samples with every mover in the same place (before a start, after a stop,
a dwell) share one field, its *version*. At time t the version of the nearest sample
holds, so a mover is never farther than half the spacing from where its field has it.

A pure function of the scenario and the tick: the in-process engine, the lock-step
orchestrator (which sends the version in every state) and the field service agree on it
bit for bit. Plain numpy.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from fluidswarm.common.movers import MoverPath

if TYPE_CHECKING:
    from fluidswarm.common.scenario import Scenario

SPACING_H = 0.5
"""The default `field.mover_spacing`, in smoothing lengths h."""


@dataclass(frozen=True)
class FieldVersions:
    """step: s between two samples; sample_version (S,): the version of each sample;
    offsets (V, M, 2): each mover's reference point in each version (m); times (V,):
    the first sample time of each version (s)."""

    step: float
    sample_version: np.ndarray
    offsets: np.ndarray
    times: np.ndarray

    @classmethod
    def from_scenario(cls, scn: Scenario) -> FieldVersions | None:
        """The versions of a scenario whose field has its movers in it; None when it has
        no mover or `field.movers` is false (one static field, as in the paper)."""
        movers = scn.domain.movers
        if not movers or not scn.field.movers:
            return None
        paths = [MoverPath(m) for m in movers]
        spacing = scn.field.mover_spacing or SPACING_H * scn.sph.h
        step = spacing / max(m.speed for m in movers)
        count = int(scn.time.duration / step + 0.5) + 1
        t = np.arange(count) * step
        at = np.stack([np.array([p.offset(float(ti)) for p in paths]) for ti in t])  # (S, M, 2)
        new = np.ones(count, bool)
        new[1:] = (at[1:] != at[:-1]).any(axis=(1, 2))
        sample_version = np.cumsum(new) - 1
        return cls(step, sample_version, at[new], t[new])

    @property
    def count(self) -> int:
        return len(self.offsets)

    def at_time(self, t: float) -> int:
        """The version that holds at simulated time t (s): the nearest sample's."""
        i = min(max(int(t / self.step + 0.5), 0), len(self.sample_version) - 1)
        return int(self.sample_version[i])

    def at_tick(self, tick: int, dt: float) -> int:
        return self.at_time(tick * dt)

    def obstacles(self, scn: Scenario, version: int) -> list[list[tuple[float, float]]]:
        """The movers' polygons (m, world frame) in `version`, as scenario obstacles."""
        out = []
        for m, offset in zip(scn.domain.movers, self.offsets[version], strict=True):
            poly = np.asarray(m.polygon, dtype=float) + offset
            out.append([(float(x), float(y)) for x, y in poly])
        return out

    def scenario(self, scn: Scenario, version: int) -> Scenario:
        """`scn` with its movers of `version` as static obstacles: the field of it is the
        version's (solved and cached as any other field)."""
        obstacles = [*scn.domain.obstacles, *self.obstacles(scn, version)]
        domain = scn.domain.model_copy(update={"obstacles": obstacles, "movers": []})
        return scn.model_copy(update={"domain": domain})
