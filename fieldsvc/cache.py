"""The on-disk field cache: one .npz per geometry, written atomically.

Key: sha256 of the scenario parts the field depends on (domain, pattern, field
settings, sph.h which sizes the electrode) and FORMAT_VERSION. Two scenarios that
differ only in swarm, network or time settings share a field. Location:
$FLUIDSWARM_CACHE, else ~/.cache/fluidswarm/fields/.

A file is written to a temporary name in the same directory and renamed over the
target (os.replace is atomic on POSIX), so a crash or a concurrent writer never
leaves a half-written cache; a file that cannot be read, or that carries another
key, is treated as missing.
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from fluidswarm.common.scenario import Scenario

# Bump whenever what is stored, or how it is computed, changes.
FORMAT_VERSION = 2  # 2: the region map is stored with the field
ENV_VAR = "FLUIDSWARM_CACHE"


def cache_key(scn: Scenario) -> str:
    parts = {
        "format": FORMAT_VERSION,
        "domain": scn.domain.model_dump(mode="json", exclude={"movers"}),  # not in the field
        "pattern": scn.pattern.model_dump(mode="json"),
        # One field's solution: not which movers go into it, nor how the robots ask.
        "field": scn.field.model_dump(mode="json", exclude={"movers", "mover_spacing"}),
        "h": scn.sph.h,
    }
    text = json.dumps(parts, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


def cache_dir() -> Path:
    env = os.environ.get(ENV_VAR)
    return Path(env) if env else Path.home() / ".cache" / "fluidswarm" / "fields"


def cache_path(scn: Scenario, directory: str | Path | None = None) -> Path:
    return Path(directory if directory is not None else cache_dir()) / f"{cache_key(scn)}.npz"


def load(path: Path, key: str) -> dict[str, np.ndarray] | None:
    """The arrays stored at `path`, or None if it is missing, unreadable or not `key`'s."""
    try:
        with np.load(path, allow_pickle=False) as npz:
            arrays = {name: npz[name] for name in npz.files}
    except Exception:  # whatever a damaged file raises, it is unusable: recompute
        return None
    if str(arrays.get("key", "")) != key:
        return None
    return arrays


def save(path: Path, key: str, arrays: dict[str, np.ndarray]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.stem}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            np.savez(f, key=np.array(key), **arrays)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
