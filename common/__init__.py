"""What every layer shares (docs/architecture.md, "Layers"): the scenario model, the
errors a command reports, what a robot is told and the messages it exchanges, the
channel state, the movers and field versions, a run's result. Imports neither agent/
nor orchestrator/; every name loads on first use (the scenario model loads pydantic)."""

from fluidswarm.common.exports import lazy_exports

__all__, __getattr__, __dir__ = lazy_exports(
    __name__,
    {
        "ControllerError": "errors",
        "EmulationError": "errors",
        "ScenarioError": "errors",
        "Scenario": "scenario",
        "load_scenario": "scenario",
        "parse_override": "scenario",
        "scenario_from_dict": "scenario",
        "CONFIG_FORMAT": "robotconfig",
        "RobotConfig": "robotconfig",
        "ChannelState": "channel",
        "Zone": "channel",
        "CellChoice": "cells",
        "Placement": "faults",
        "MoverPath": "movers",
        "FieldVersions": "fieldversions",
        "RunResult": "runresult",
        "Sender": "zenohconf",
        "fluidswarm_version": "version",
    },
)
