"""The errors a fluidswarm command reports to its user as a message, not a traceback.

Light on purpose: every process imports this module (the robot processes included),
so it imports nothing.
"""

from __future__ import annotations


class ScenarioError(ValueError):
    """A scenario or a command line that cannot be used. The message names the key (or
    the option) and the problem."""


class EmulationError(RuntimeError):
    """A robot or the field service failed or never answered: the run cannot go on."""
