"""The experimenter's side (docs/architecture.md): the run record, the metrics and their
registry, the figures, the robots' states, and sweeps (their grid, executors, report).
Every name loads on first use (matplotlib and scipy.stats only when drawing)."""

from fluidswarm.common.exports import lazy_exports

__all__, __getattr__, __dir__ = lazy_exports(
    __name__,
    {
        "RunRecorder": "record",
        "load_trajectory": "record",
        "METRICS": "metrics",
        "Metric": "metrics",
        "MetricInputs": "metrics",
        "compute_metrics": "metrics",
        "render_figures": "figures",
        "frame_states": "states",
        "robot_states": "states",
        "Axis": "sweep_grid",
        "Cell": "sweep_grid",
        "parse_axes": "sweep_grid",
        "Executor": "executors",
        "LocalProcesses": "executors",
        "DaskCluster": "cluster",
    },
)
