"""The installed fluidswarm's version, read from its package metadata.

Imports nothing at module level: `fluidswarm --version` and a sweep's workers use it,
and importlib.metadata is loaded only when a version is asked for (it is not worth
loading in every robot process, which starts in orchestrator/cli.py).
"""

from __future__ import annotations

NOT_INSTALLED = "unknown (not installed)"
"""The version said for a source tree that was never installed."""


def fluidswarm_version() -> str:
    """The installed fluidswarm's version (its package metadata), or NOT_INSTALLED."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("fluidswarm")
    except PackageNotFoundError:  # run from a source tree that was never installed
        return NOT_INSTALLED
