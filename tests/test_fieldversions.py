"""Movers in the field (common/fieldversions.py, fieldsvc/fieldset.py): a version per
sample of the movers' paths, the nearest one at a tick, dwells sharing one; the field
of a version flows around the mover where the static one runs through it; and a robot
process asks for the version its state names, so lock-step keeps the in-process bits."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from fluidswarm.common.fieldversions import FieldVersions
from fluidswarm.common.scenario import load_scenario, parse_override
from fluidswarm.fieldsvc.electrostatic import Field
from fluidswarm.fieldsvc.fieldset import FieldSet
from fluidswarm.orchestrator import cli
from fluidswarm.orchestrator.lab.record import load_trajectory

SCENARIOS = Path(__file__).resolve().parent.parent / "scenarios"
SMALL = [
    "swarm.count=6",
    "time.duration=1.0",
    "domain.movers=[{polygon=[[-0.5, -0.5], [0.5, -0.5], [0.5, 0.5], [-0.5, 0.5]], "
    "waypoints=[[30.0, 30.0], [30.0, 28.0]], speed=4.0, start=0.2}]",
]
"""Six robots of the crossing scenario and a 1 m box above the circle that moves 2 m
down in 0.5 s and stops above the band: 6 versions (every 0.125 s while it moves)."""


def small() -> object:
    return load_scenario(SCENARIOS / "fig3_crossing.toml", dict(map(parse_override, SMALL)))


def test_versions_sample_the_paths_and_a_dwell_shares_one() -> None:
    scn = small()
    v = FieldVersions.from_scenario(scn)
    assert v is not None and v.step == 0.125  # 0.5 m (h / 2) at 4 m/s
    # At 0 and 0.125 s still waiting: one version; then 29.8, 29.3, 28.8, 28.3 and 28.0.
    assert v.count == 6 and v.times.tolist() == [0.0, 0.25, 0.375, 0.5, 0.625, 0.75]
    assert v.offsets[0].tolist() == [[30.0, 30.0]] and v.offsets[-1].tolist() == [[30.0, 28.0]]
    assert v.at_time(0.0) == 0 == v.at_time(0.18)  # nearest sample 0.125 s: waiting
    assert v.at_time(0.2) == 1 == v.at_time(0.3)  # nearest 0.25 s: moved 0.2 m
    assert v.at_time(0.32) == 2
    assert v.at_time(0.9) == v.at_time(1.0) == 5  # stopped at 0.7 s: one version
    off = scn.model_copy(update={"field": scn.field.model_copy(update={"movers": False})})
    assert FieldVersions.from_scenario(off) is None
    still = load_scenario(SCENARIOS / "fig3_circle_obstacle.toml")
    assert FieldVersions.from_scenario(still) is None  # no movers: one static field


def test_the_field_of_a_version_flows_around_the_mover() -> None:
    scn = small()
    fields = FieldSet.from_scenario(scn)
    static = Field.from_scenario(scn)  # what field.movers = false uses
    # Above the stopped box (27.5 to 28.5 m, the band's top at 26 m), off its axis, and
    # beside it: the static field runs straight down through it to the band; the
    # version's leads away from the box and around it.
    pts = np.array([[30.4, 28.8], [30.8, 28.0], [29.2, 28.0]])
    moving, still = fields.at(fields.count - 1).direction(pts), static.direction(pts)
    assert (still[:, 1] < -0.98).all()  # down, whatever is in the way
    assert moving[0, 0] > 0.4 and moving[0, 1] > 0.8  # up and to its right side
    assert moving[1, 0] > 0.9 and moving[2, 0] < -0.9  # away from its sides
    assert fields.version_at(0) == 0 and fields.version_at(round(0.9 / scn.time.dt)) == 5


@pytest.mark.processes
def test_robot_processes_ask_for_the_version_of_their_state(tmp_path: Path) -> None:
    """The six robots in lock-step get the in-process bits while the field changes
    under them (every version change a new tile for every robot)."""
    out = {}
    for engine in ("inproc", "processes"):
        out[engine] = tmp_path / engine
        argv = ["run", str(SCENARIOS / "fig3_crossing.toml"), "--out", str(out[engine])]
        argv += ["--engine", engine, "--record-every", "1", "--quiet"]
        assert cli.main(argv + [a for s in SMALL for a in ("--set", s)]) == 0
    a, b = load_trajectory(out["inproc"]), load_trajectory(out["processes"])
    for key in ("x", "v", "telemetry"):
        assert np.array_equal(a[key], b[key]), key
    logs = (out["processes"] / "processes").glob("agent-*.log")
    tiles = [int(text.split("field tiles ")[1].split(",")[0]) for text in map(Path.read_text, logs)]
    assert min(tiles) >= 6  # a new tile at each of the 5 version changes, and the first
    ledger = json.loads((out["processes"] / "ledger.json").read_text())
    assert sum(ledger["messages"]["robots_field_failures"]) == 0


def test_the_service_answers_each_version_and_refuses_one_the_run_lacks() -> None:
    from fluidswarm.common import fieldtile, wire
    from fluidswarm.fieldsvc.service import FieldService

    scn = small()
    fields = FieldSet.from_scenario(scn)
    service = FieldService(fields, "fluidswarm/t/field")
    x, y = 30.8, 28.0
    for version in (0, fields.count - 1):
        ok, body = service.answer(wire.encode_point_request(x, y, version))
        assert ok and wire.decode_point_reply(body)[1:3] == tuple(
            fields.at(version).direction(np.array([[x, y]]))[0]
        )
    ok, body = service.answer(fieldtile.encode_tile_request(x, y, fields.count))
    assert not ok and b"field version 6: this run has 0 to 5" in body
    for bad in (-1, True, 1.5):
        ok, body = service.answer(wire.encode({"x": x, "y": y, "version": bad}))
        assert not ok and b"version must be an integer" in body
    assert service.counts.malformed == 4 and service.counts.ok == 2


def test_a_mover_over_the_band_is_solved_and_one_over_all_of_it_is_refused() -> None:
    """A box over the band's left side cuts it (the band's seed point may lie under it):
    solved. A box over the whole circle leaves no band: the error names the mover, the
    time and where it is."""
    scn = small()
    v = FieldVersions.from_scenario(scn)
    over = v.scenario(scn, 0)
    box = [(25.3, 19.0), (27.3, 19.0), (27.3, 21.0), (25.3, 21.0)]
    over = over.model_copy(
        update={
            "domain": over.domain.model_copy(update={"obstacles": [*over.domain.obstacles, box]})
        }
    )
    from fluidswarm.fieldsvc.regions import REGION_BAND

    V, E, region = Field.solve(over).sample(np.array([[24.5, 20.0], [23.0, 20.0]]))
    assert region[0] == REGION_BAND and V[0] == 0.0  # the band left of the box is band
    assert 0.0 < V[1] < 1.0 and E[1, 0] > 0.9  # and the field outside leads to it
    mover = (
        "{polygon=[[-7, -7], [7, -7], [7, 7], [-7, 7]], waypoints=[[30, 20], [30, 21]], speed=1}"
    )
    covers = load_scenario(
        SCENARIOS / "fig3_crossing.toml",
        dict(
            map(
                parse_override,
                [
                    "time.duration=1.0",
                    "swarm.count=6",
                    'swarm.start={kind="grid", origin=[3, 30], rows=2, cols=3}',
                    f"domain.movers=[{mover}]",
                ],
            )
        ),
    )
    with pytest.raises(ValueError, match=r"at t = 0 s \(domain.movers\[0\] at \(30, 20\)\)"):
        FieldSet.from_scenario(covers, workers=1)
