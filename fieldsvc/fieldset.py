"""`FieldSet`: every field a run needs, one without movers or one per mover version
(common/fieldversions.py), solved ahead in parallel and cached like any field.

    fields = FieldSet.from_scenario(scn)
    fields.at_tick(tick).direction(xy)    # the field of the movers where they are then

Every version is the scenario with its movers as static obstacles where they are at the
version's sample time, so each is solved, checked and cached as any field is
(fieldsvc/electrostatic.py, fieldsvc/cache.py); a second run of the same scenario loads them all
from the cache. All share the sampler's grid frame (the domain's bounds and spacing), so
a field tile or a cache model works alike in every version.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from concurrent.futures import Future, ProcessPoolExecutor, ThreadPoolExecutor

from fluidswarm.common.fieldversions import FieldVersions
from fluidswarm.common.scenario import Scenario
from fluidswarm.fieldsvc import cache
from fluidswarm.fieldsvc.electrostatic import Field
from fluidswarm.fieldsvc.sampler import Grid


class FieldSet:
    """The field of each version (one field, version 0, without versions), loaded from
    the cache when first asked for; at most KEEP versions are held at once (the run
    moves forward in time: an evicted one is loaded again if asked for). When version v
    is asked for, v + 1 is loaded on a thread of its own, which the run's own thread
    then does not wait for (the field is the same whichever thread loaded it). Loading
    is mostly file reading, which leaves the interpreter lock to the run: the region
    map comes from the cache too (fieldsvc/cache.py), since building it on the thread
    took the lock from the run for ~0.2 s a version."""

    KEEP = 4

    def __init__(
        self, scenarios: list[Scenario | None], versions: FieldVersions | None, dt: float
    ) -> None:
        self.scenarios = scenarios
        self.versions = versions
        self.dt = dt
        self._held: dict[int, Field] = {}
        self._next: tuple[int, Future[Field]] | None = None
        self._loader: ThreadPoolExecutor | None = None

    @classmethod
    def of(cls, field: Field | FieldSet) -> FieldSet:
        """The fields of a run without movers in its field: `field` alone (a FieldSet as
        it is). Anything with a Field's methods will do (tests give stand-ins)."""
        if isinstance(field, FieldSet):
            return field
        fields = cls([getattr(field, "scenario", None)], None, 0.0)
        fields._held[0] = field
        return fields

    @property
    def count(self) -> int:
        return len(self.scenarios)

    @property
    def base(self) -> Field:
        """The field at the start (version 0): what the figures draw."""
        return self.at(0)

    @property
    def grid(self) -> Grid:
        """The sampler's grid of version 0; every version's has the same frame."""
        return self.base.grid

    def version_at(self, tick: int) -> int:
        return 0 if self.versions is None else self.versions.at_tick(tick, self.dt)

    def at(self, version: int) -> Field:
        """The field of `version` (IndexError for one the run does not have)."""
        field = self._held.get(version)
        if field is None:
            if not 0 <= version < len(self.scenarios):
                raise IndexError(f"field version {version}: the run has 0 to {self.count - 1}")
            if self._next is not None and self._next[0] == version:
                field = self._next[1].result()
                self._next = None
            else:
                field = _prepared(self.scenarios[version])
            if len(self._held) >= self.KEEP:
                del self._held[max(self._held, key=lambda v: abs(v - version))]
            self._held[version] = field
            self._prefetch(version + 1)
        return field

    def _prefetch(self, version: int) -> None:
        if version >= len(self.scenarios) or version in self._held or self._next is not None:
            return
        if self._loader is None:
            self._loader = ThreadPoolExecutor(1, thread_name_prefix="fieldset")
        self._next = (version, self._loader.submit(_prepared, self.scenarios[version]))

    def at_tick(self, tick: int) -> Field:
        return self.at(self.version_at(tick))

    @classmethod
    def from_scenario(
        cls,
        scn: Scenario,
        log: Callable[[str], None] = lambda line: None,
        workers: int | None = None,
    ) -> FieldSet:
        """The scenario's fields, every version in the cache (the missing ones solved on
        `workers` processes, default the CPUs). A version that cannot be solved raises
        ValueError naming the movers, the time and their positions."""
        versions = FieldVersions.from_scenario(scn)
        if versions is None:
            return cls.of(Field.from_scenario(scn))  # solved or loaded now
        t0 = time.perf_counter()
        scenarios = [versions.scenario(scn, v) for v in range(versions.count)]
        missing = [v for v, s in enumerate(scenarios) if not cache.cache_path(s).exists()]
        if missing:
            log(
                f"field: solving {len(missing)} of {versions.count} mover versions (every "
                f"{versions.step:.3g} s of the run) on {workers or os.cpu_count()} processes"
            )
            with ProcessPoolExecutor(max_workers=workers) as pool:
                solved = pool.map(_solved, [scenarios[v] for v in missing])
                for v, done in zip(missing, solved, strict=True):
                    if done is not None:
                        raise ValueError(_unsolvable(versions, v, done))
        fields = cls(scenarios, versions, scn.time.dt)
        size = fields.base.grid.values.nbytes
        log(
            f"field: {versions.count} mover versions in the cache after "
            f"{time.perf_counter() - t0:.1f} s ({size / 1e6:.0f} MB each, at most "
            f"{cls.KEEP} held)"
        )
        return fields


def _prepared(scn: Scenario | None) -> Field:
    """A version's field from the cache, its region map built."""
    field = Field.from_scenario(scn)
    field.prepare()
    return field


def _solved(scn: Scenario) -> str | None:
    """Solve and cache one version (in a worker process): None, or why it failed."""
    try:
        Field.from_scenario(scn)
    except Exception as err:  # reported with the mover and the time by the caller
        return f"{type(err).__name__}: {err}"
    return None


def _unsolvable(versions: FieldVersions, v: int, why: str) -> str:
    where = ", ".join(
        f"domain.movers[{i}] at ({x:.3g}, {y:.3g})" for i, (x, y) in enumerate(versions.offsets[v])
    )
    return (
        f"the field with the movers where they are at t = {versions.times[v]:.3g} s ({where}) "
        f"cannot be solved: {why}; change the mover's path, or set field.movers = false"
    )
