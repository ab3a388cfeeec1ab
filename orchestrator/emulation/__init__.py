"""The emulation (docs/architecture.md, "Engines"): the robots as OS processes over
zenoh, in lock-step or in real time; the `Fleet` and its parts, the launch, the router.
Every name loads on first use."""

from fluidswarm.common.exports import lazy_exports

__all__, __getattr__, __dir__ = lazy_exports(
    __name__,
    {
        "Fleet": "fleet",
        "Admission": "admission",
        "Liveliness": "liveliness",
        "Switches": "switches",
        "Processes": "processes",
        "RobotReports": "reports",
        "LockstepRobots": "lockstep_robots",
        "RealtimeRobots": "realtime_robots",
        "NoStepTimes": "steptimes",
        "StepTimes": "steptimes",
        "fleet_launched": "launch",
        "serve": "zenoh_router",
    },
)
