"""A compromise fault on the robot's side: the programs a robot may run, and the switches
that choose one (docs/security.md, "Compromise switches").

The assignment names the robot's own controller (program 0) and the alternates the run's
compromise faults switch robots to (programs 1, 2, ...: `RobotConfig.alternates`); each
was loaded and checked against the orchestrator's source with the assignment
(agent/process.py). A `Switch` arrives on the robot's state key, where only the
orchestrator may put (common/security.py), and is acted on only if its MAC is the one of
this robot's slot secret, which only it and the orchestrator know, and its program is one
of those: the controller is replaced by a new instance constructed at the switch's tick
(agent.runtime.RobotRuntime.switch). Anything else is refused, counted (`refused`, in
every control) and said in the robot's log; the robot carries on with what it ran.

The orchestrator repeats the switch in force before each state it sends (a real-time
robot keeps only its newest states, and a switch lost behind them would go unnoticed), so
a switch equal to the one in force is ignored.
"""

from __future__ import annotations

import sys
from typing import Any

from fluidswarm.agent import controllers
from fluidswarm.agent.controller import Controller
from fluidswarm.agent.runtime import RobotRuntime, honest_of
from fluidswarm.common import messages
from fluidswarm.common.robotconfig import RobotConfig

SAID = 3
"""Refusals written to the robot's log one by one; the rest are counted only."""


class Programs:
    """What robot `slot` (slot secret `secret`) may run, and which switch is in force."""

    def __init__(
        self, config: RobotConfig, own: type[Controller], slot: int, secret: bytes
    ) -> None:
        self.slot = slot
        self.secret = secret
        self.choices: list[tuple[type[Controller], dict[str, Any]]] = [
            (own, dict(config.controller.params)),
            *(
                (controllers.load(controllers.Spec(a.use, a.file, a.cls)), dict(a.params))
                for a in config.alternates
            ),
        ]
        self.honest = honest_of(config)
        self.current: messages.Switch | None = None  # None: its own, since the start
        self.refused = 0

    def take(self, switches: list[messages.Switch], runtime: RobotRuntime) -> None:
        """Act on the authentic switches among `switches` (in order of arrival)."""
        for s in switches:
            if s == self.current:
                continue  # the orchestrator's repeat of the switch in force
            if not messages.authentic_switch(s, self.secret, self.slot):
                self._refuse(s, "its MAC is not this robot's: the orchestrator did not send it")
            elif s.program >= len(self.choices):
                self._refuse(
                    s, f"this robot has programs 0 to {len(self.choices) - 1} (its assignment's)"
                )
            else:
                cls, params = self.choices[s.program]
                runtime.switch(cls, params, s.tick, self.honest)
                self.current = s
                print(
                    f"agent {self.slot}: switched to program {s.program} ({cls.name}) at tick "
                    f"{s.tick}",
                    file=sys.stderr,
                    flush=True,
                )

    def _refuse(self, s: messages.Switch, why: str) -> None:
        self.refused += 1
        if self.refused <= SAID:
            more = "; further refusals are counted only" if self.refused == SAID else ""
            print(
                f"agent {self.slot}: refused a switch to program {s.program} at tick {s.tick}: "
                f"{why}; running as before{more}",
                file=sys.stderr,
                flush=True,
            )
