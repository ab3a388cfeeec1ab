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
import struct
import tempfile
import zipfile
from pathlib import Path
from typing import TYPE_CHECKING, BinaryIO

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


DIRECT_BYTES = 1 << 20
"""Arrays at least this large are read from the file in one call (`load`)."""


def load(path: Path, key: str) -> dict[str, np.ndarray] | None:
    """The arrays stored at `path`, or None if it is missing, unreadable or not `key`'s.

    The large ones (the grid's values: 16 MB for fig3) are read straight into their
    array in one call, past zipfile's chunked reading and its checksum: a run whose
    movers change the field loads a version every few hundred ticks, and that reading
    was most of what a version cost (~20 ms a version; ~8 ms now, most of it the
    field's own checks). A file cut short fails here, and the field's own checks
    (shape, finite values) follow. (Mapping the file instead was measured: every field
    lookup on the mapped pages then ran 2-3x slower on this machine.)"""
    try:
        with zipfile.ZipFile(path) as z, open(path, "rb") as f:
            arrays = {}
            for info in z.infolist():
                name = info.filename.removesuffix(".npy")
                if info.compress_type == zipfile.ZIP_STORED and info.file_size >= DIRECT_BYTES:
                    arrays[name] = _read_direct(path, f, info)
                else:
                    with z.open(info) as member:
                        arrays[name] = np.lib.format.read_array(member, allow_pickle=False)
    except Exception:  # whatever a damaged file raises, it is unusable: recompute
        return None
    if str(arrays.get("key", "")) != key:
        return None
    return arrays


def _read_direct(path: Path, f: BinaryIO, info: zipfile.ZipInfo) -> np.ndarray:
    """The .npy member `info` of the uncompressed zip open as `f`, read in one call."""
    f.seek(info.header_offset)
    local = f.read(30)  # the member's local header: its name and extra field follow
    if local[:4] != b"PK\x03\x04":
        raise ValueError(f"{path}: {info.filename} has no local header")
    name_len, extra_len = struct.unpack("<HH", local[26:30])
    start = info.header_offset + 30 + name_len + extra_len
    f.seek(start)
    version = np.lib.format.read_magic(f)
    shape, fortran, dtype = (
        np.lib.format.read_array_header_1_0(f)
        if version == (1, 0)
        else np.lib.format.read_array_header_2_0(f)
    )
    out = np.empty(shape, dtype, order="F" if fortran else "C")
    if dtype.hasobject or f.tell() - start + out.nbytes != info.file_size:
        raise ValueError(f"{path}: {info.filename} is not the array its header says")
    if f.readinto(memoryview(out).cast("B")) != out.nbytes:
        raise ValueError(f"{path}: {info.filename} is cut short")
    return out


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
