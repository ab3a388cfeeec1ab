"""The on-disk field cache: hits skip the solve, damage is repaired, keys follow geometry."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from field_helpers import SCENARIOS, small_scenario

from fluidswarm.common.scenario import Scenario, load_scenario
from fluidswarm.fieldsvc import Field, cache


def _small() -> Scenario:
    return small_scenario()


def _no_solving(monkeypatch: pytest.MonkeyPatch) -> None:
    def refuse(scn: Scenario) -> Field:
        raise AssertionError("solved although the cache should have answered")

    monkeypatch.setattr(Field, "solve", classmethod(lambda cls, scn: refuse(scn)))


def _probe(field: Field) -> tuple[np.ndarray, ...]:
    xy = np.random.default_rng(0).uniform(-1, 9, (2000, 2))
    return field.sample(xy)


def test_a_hit_gives_identical_arrays_without_solving(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    first = Field.from_scenario(_small(), cache_dir=tmp_path)
    assert first.info.source == "solved"
    assert first.info.cache_path == cache.cache_path(_small(), tmp_path)
    assert first.info.cache_path.is_file()

    _no_solving(monkeypatch)
    second = Field.from_scenario(_small(), cache_dir=tmp_path)
    assert second.info.source == "cache"
    monkeypatch.setattr(cache, "DIRECT_BYTES", 1000)  # the values read in one call: same
    direct = Field.from_scenario(_small(), cache_dir=tmp_path)
    assert direct.grid.values.tobytes() == first.grid.values.tobytes()
    assert second.grid.values.tobytes() == first.grid.values.tobytes()
    assert (second.grid.x0, second.grid.y0, second.grid.spacing) == (
        first.grid.x0,
        first.grid.y0,
        first.grid.spacing,
    )
    for a, b in zip(_probe(first), _probe(second), strict=True):
        assert a.tobytes() == b.tobytes()
    assert second.info.dofs == first.info.dofs > 0


def _garbage(path: Path, other: Path) -> None:
    path.write_bytes(b"not an npz file at all")


def _truncated(path: Path, other: Path) -> None:
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])


def _another_geometry(path: Path, other: Path) -> None:
    path.write_bytes(other.read_bytes())


def _bad_probe_index(path: Path, other: Path) -> None:
    with np.load(path) as npz:
        arrays = {name: npz[name] for name in npz.files}
    arrays["map_probe"][np.flatnonzero(arrays["map_probe"] >= 0)[0]] = len(arrays["probe_ref"])
    key = arrays.pop("key")
    cache.save(path, str(key), arrays)


@pytest.mark.parametrize("damage", [_garbage, _truncated, _another_geometry, _bad_probe_index])
def test_a_damaged_or_foreign_file_is_recomputed(
    tmp_path: Path, damage: object, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(cache, "DIRECT_BYTES", 1000)  # the small grid's values read directly
    good = Field.from_scenario(_small(), cache_dir=tmp_path)
    other = Field.from_scenario(small_scenario(radius=2.5), cache_dir=tmp_path)
    damage(good.info.cache_path, other.info.cache_path)

    again = Field.from_scenario(_small(), cache_dir=tmp_path)
    assert again.info.source == "solved"
    assert again.grid.values.tobytes() == good.grid.values.tobytes()
    assert Field.from_scenario(_small(), cache_dir=tmp_path).info.source == "cache"


def test_a_crash_while_writing_leaves_no_file(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    def crash(*args: object, **kwargs: object) -> None:
        raise KeyboardInterrupt

    monkeypatch.setattr(np, "savez", crash)
    with pytest.raises(KeyboardInterrupt):
        Field.from_scenario(_small(), cache_dir=tmp_path)
    assert list(tmp_path.iterdir()) == []
    monkeypatch.undo()
    Field.from_scenario(_small(), cache_dir=tmp_path)
    assert [p.suffix for p in tmp_path.iterdir()] == [".npz"]


def test_without_the_cache_nothing_is_read_or_written(tmp_path: Path) -> None:
    field = Field.from_scenario(_small(), use_cache=False, cache_dir=tmp_path)
    assert field.info.source == "solved" and field.info.cache_path is None
    assert list(tmp_path.iterdir()) == []


def test_the_environment_variable_sets_the_default_directory(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv(cache.ENV_VAR, str(tmp_path))
    field = Field.from_scenario(_small())
    assert field.info.cache_path.parent == tmp_path


def test_the_key_follows_the_geometry_only() -> None:
    path = SCENARIOS / "fig2_field.toml"
    base = cache.cache_key(load_scenario(path))
    same = {"swarm.count": 9, "time.duration": 5.0, "network.loss": 0.3, "control.c1": 2.0}
    for key, value in same.items():
        assert cache.cache_key(load_scenario(path, {key: value})) == base, key
    differ = {
        "pattern.band": 0.9,
        "pattern.radius": 6.0,
        "field.mesh_size": 0.4,
        "field.grid_spacing": 0.1,
        "field.order": 1,
        "sph.h": 1.2,
        "domain.safety_margin": 0.2,
    }
    for key, value in differ.items():
        assert cache.cache_key(load_scenario(path, {key: value})) != base, key
    # The same geometry under another name shares the field.
    assert cache.cache_key(load_scenario(SCENARIOS / "fig3_circle_obstacle.toml")) == base


def test_the_region_map_comes_from_the_cache_as_it_was_built(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Building the map is the cost a run with mover versions paid per version: a hit
    takes the stored one, the same codes, probes and edges as one built from scratch."""
    from fluidswarm.fieldsvc.regionmap import RegionMap

    Field.from_scenario(_small(), cache_dir=tmp_path)
    built = RegionMap.build(
        Field.from_scenario(_small(), use_cache=False)._regions,
        Field.from_scenario(_small(), cache_dir=tmp_path).grid,
    )
    monkeypatch.setattr(RegionMap, "build", classmethod(lambda *a: pytest.fail("map built")))
    stored = Field.from_scenario(_small(), cache_dir=tmp_path)
    assert stored.info.source == "cache"
    assert stored._map is not None
    assert stored._map.codes.tobytes() == built.codes.tobytes()
    assert stored._map.probe.tobytes() == built.probe.tobytes()
    assert list(stored._map.probes) == list(built.probes) and len(built.probes) > 0
    _probe(stored)  # answers without building one
