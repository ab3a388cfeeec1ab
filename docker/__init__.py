"""The docker files (image, compose files, scripts), installed with the package as
`fluidswarm.docker` so that `fluidswarm deploy` works from any folder."""

from __future__ import annotations

from pathlib import Path

FOLDER = Path(__file__).resolve().parent
