"""Where the engine's frames go: `FrameSink`, what takes one tick's frame (the run record,
orchestrator/lab/record.py; the live view's publisher, orchestrator/view/publisher.py),
`Tee` handing every frame to several, and `Frames`, the in-memory sink.

The engine (orchestrator/sim/engine.py) hands each recorded tick's x, v and telemetry to
the sink it runs with and knows nothing else of where they go.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np


class FrameSink(Protocol):
    def append(
        self, tick: int, t: float, x: np.ndarray, v: np.ndarray, telemetry: np.ndarray
    ) -> None:
        """One tick: x, v (N, 2) m and m/s, telemetry (N, M) (the controller's, held
        since each robot's last control step; NaN before its first)."""
        ...


class Tee:
    """A FrameSink handing every frame to several (a record and a live view)."""

    def __init__(self, *sinks: FrameSink) -> None:
        self.sinks = sinks

    def append(
        self, tick: int, t: float, x: np.ndarray, v: np.ndarray, telemetry: np.ndarray
    ) -> None:
        for sink in self.sinks:
            sink.append(tick, t, x, v, telemetry)


@dataclass
class Frames:
    """An in-memory FrameSink keeping every `every`-th tick and the last one."""

    every: int = 1

    def __post_init__(self) -> None:
        self.tick: list[int] = []
        self.x: list[np.ndarray] = []
        self.v: list[np.ndarray] = []
        self.telemetry: list[np.ndarray] = []
        self._last: tuple[int, np.ndarray, np.ndarray, np.ndarray] | None = None

    def append(
        self, tick: int, t: float, x: np.ndarray, v: np.ndarray, telemetry: np.ndarray
    ) -> None:
        frame = (tick, x.copy(), v.copy(), telemetry.copy())
        if tick % self.every == 0:
            self._keep(frame)
            self._last = None
        else:
            self._last = frame

    def _keep(self, frame: tuple[int, np.ndarray, np.ndarray, np.ndarray]) -> None:
        self.tick.append(frame[0])
        self.x.append(frame[1])
        self.v.append(frame[2])
        self.telemetry.append(frame[3])

    def arrays(self, dt: float) -> dict[str, np.ndarray]:
        """tick (T,), t (T,) s, x, v (T, N, 2), telemetry (T, N, M)."""
        if self._last is not None:
            self._keep(self._last)
            self._last = None
        tick = np.asarray(self.tick, dtype=np.int64)
        return {
            "tick": tick,
            "t": tick * dt,
            "x": np.stack(self.x),
            "v": np.stack(self.v),
            "telemetry": np.stack(self.telemetry),
        }
