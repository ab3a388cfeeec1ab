"""The simulated world (docs/architecture.md, "Engines"): the one tick loop, the
in-process robots, physics, contacts, proximity, sensing, the radio's channel and the
field caches' model. Never imports emulation/, lab/ or view/; every name loads on first
use."""

from fluidswarm.common.exports import lazy_exports

__all__, __getattr__, __dir__ = lazy_exports(
    __name__,
    {
        "Engine": "engine",
        "FrameSink": "frames",
        "Frames": "frames",
        "Robots": "engine",
        "RunSummary": "engine",
        "InprocRobots": "inproc",
        "inproc_engine": "inproc",
        "WallClock": "clock",
        "FieldCacheModel": "field_cache_model",
        "Channel": "radio_channel",
        "World": "physics",
        "PairList": "proximity",
        "BodySensor": "sensing",
    },
)
