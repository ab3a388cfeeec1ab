"""The one exception a scenario that cannot be used raises, kept apart from the scenario
model so that the `fluidswarm` entry point (which every robot process runs) can catch
it without loading pydantic or shapely."""

from __future__ import annotations


class ScenarioError(ValueError):
    """A scenario (file, --set option or assignment) that cannot be used.

    The message starts with where the problem is (the file and, where known, its line:
    `scen.toml:12: ...`; or the option: `--set network.los=0.1: ...`), then names the key
    as written in TOML and the problem; one line per problem."""
