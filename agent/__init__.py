"""One robot (docs/architecture.md, "Layers"): the controller interface, the robot
runtime around a controller, its radio, its zenoh side and the loops of a robot process.
Imports only common/; every name loads on first use (a robot process loads no numpy
through this package)."""

from fluidswarm.common.exports import lazy_exports

__all__, __getattr__, __dir__ = lazy_exports(
    __name__,
    {
        "Action": "controller",
        "Controller": "controller",
        "Heard": "controller",
        "Observation": "controller",
        "Param": "controller",
        "Params": "controller",
        "Robot": "controller",
        "BatchAction": "batch",
        "BatchObservation": "batch",
        "BatchRobots": "batch",
        "Bodies": "batch",
        "Neighbours": "batch",
        "neighbour_sum": "batch",
        "RobotRuntime": "runtime",
        "Programs": "switching",
        "Radio": "radio",
        "LinkBursts": "receiver",
        "RobotRadio": "receiver",
        "Timing": "transport",
        "Transport": "transport",
        "LockstepRobot": "lockstep",
        "serve_lockstep": "lockstep",
        "RealtimeRadio": "realtime",
        "RealtimeRobot": "realtime",
        "serve_realtime": "realtime",
    },
)
