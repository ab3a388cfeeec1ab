"""Compromise switches of robot processes: which controller each slot runs, and the
switch message that goes before each of its states.

A switch in force is repeated before every state of its slot (agent/switching.py says
why), authenticated with the slot's secret: only the orchestrator may put on state keys,
and only it and the robot know the secret (docs/security.md, "Compromise switches").
"""

from __future__ import annotations

import numpy as np

from fluidswarm.common import messages
from fluidswarm.common.faults import OWN
from fluidswarm.common.scenario import Scenario
from fluidswarm.orchestrator.loading import (
    compromise_controllers,
    compromise_programs,
    slot_controllers,
)


class Switches:
    """The switch in force of each slot (None: never switched) as its (tick, program),
    the message of it signed with the slot's secret, and the name of the controller each
    slot runs now (`names`: a failure is named with it)."""

    def __init__(self, scn: Scenario, n: int) -> None:
        self.names = [cls.name for cls, _ in slot_controllers(scn)]
        self._own_names = list(self.names)  # when not compromised
        self._programs = compromise_programs(scn)  # by fault index
        self._compromise_names = {i: c.name for i, (c, _) in compromise_controllers(scn).items()}
        self.switched: list[tuple[int, int] | None] = [None] * n
        self.messages: dict[int, bytes] = {}  # by slot: what goes before each state

    def switch(self, slots: np.ndarray, fault: int, tick: int, secrets: list[bytes | None]) -> None:
        """From `tick` on these slots run their own controller (fault OWN) or compromise
        fault `fault`'s, signed with their `secrets` (by slot)."""
        program = 0 if fault == OWN else self._programs[fault]
        for s in np.asarray(slots).tolist():
            self.switched[s] = (tick, program)
            self.sign(s, secrets[s])
            own = fault == OWN
            self.names[s] = self._own_names[s] if own else self._compromise_names[fault]

    def sign(self, slot: int, secret: bytes | None) -> None:
        """The message of the slot's switch in force, under its (current) secret."""
        switched = self.switched[slot]
        if switched is not None and secret is not None:
            self.messages[slot] = messages.encode_switch(secret, slot, *switched)
