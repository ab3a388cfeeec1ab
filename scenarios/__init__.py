"""The shipped scenarios, installed with the package as `fluidswarm.scenarios`: every
command takes one by name (`fluidswarm run fig3_circle_obstacle`) from any folder."""

from __future__ import annotations

from pathlib import Path

FOLDER = Path(__file__).resolve().parent


def names() -> list[str]:
    """The shipped scenarios' names (file stems), sorted."""
    return sorted(p.stem for p in FOLDER.glob("*.toml"))


def path(name: str) -> Path | None:
    """The shipped scenario file called `name` (with or without .toml), or None."""
    candidate = FOLDER / (name if name.endswith(".toml") else f"{name}.toml")
    return candidate if candidate.is_file() else None
