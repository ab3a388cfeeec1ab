"""The world and the experimenter (docs/architecture.md, "Layers"): a scenario loaded
and checked as a run uses it, the engines, one run from scenario to result. Its rooms
are the subpackages sim/, emulation/, lab/, view/, deploy/ and commands/; every name
loads on first use."""

from fluidswarm.common.exports import lazy_exports

__all__, __getattr__, __dir__ = lazy_exports(
    __name__,
    {
        "load_scenario": "api",
        "run": "api",
        "Caution": "checks",
        "scenario_warnings": "checks",
        "controller_of": "loading",
        "robot_config": "loading",
        "EngineSpec": "engine_factory",
        "open_engine": "engine_factory",
    },
)
