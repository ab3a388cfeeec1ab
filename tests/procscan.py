"""/proc scans the tests use to check that no process outlives a run."""

from __future__ import annotations

import os
from pathlib import Path


def live_children(pid: int | None = None) -> list[int]:
    """Pids of the live processes whose parent is `pid` (default this one; from /proc)."""
    pid = os.getpid() if pid is None else pid
    out = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
        except OSError:
            continue
        fields = stat.rsplit(")", 1)[1].split()
        if int(fields[1]) == pid and fields[0] != "Z":
            out.append(int(entry.name))
    return out
